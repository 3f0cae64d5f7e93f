//! `kinectd sim`: rendering a scene to a fakenect folder or a recording.

use std::path::PathBuf;

use clap::ValueEnum;

use crate::console::{outln, parse_count, progress_bar, CliResult};
use crate::errors::Outcome;
use crate::record::writer::{ProductChoice, RecordedProducts};

#[derive(clap::Args)]
pub struct SimArgs {
    /// The scene description (TOML).
    pub scene: PathBuf,
    /// Number of frames to render.
    #[arg(long, value_name = "N", default_value_t = 30, value_parser = parse_count)]
    pub frames: u64,
    /// Output folder (or .mcap file); it takes this name when every frame is written.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Replace OUT if an earlier simulation wrote it.
    #[arg(long)]
    pub force: bool,
    /// Output format: mcap when OUT ends in .mcap, fakenect otherwise, unless given.
    #[arg(long, value_enum)]
    pub format: Option<SimFormat>,
    /// Write only what a Kinect would have recorded, without groundtruth/.
    #[arg(long)]
    pub without_ground_truth: bool,
    /// For an MCAP recording: processed products to record beside the raw frames (`all`:
    /// images and the cloud, every 4th row and column).
    #[arg(long, value_enum, default_value_t = ProductChoice::Raw)]
    pub products: ProductChoice,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SimFormat {
    /// A libfreenect fakenect folder.
    Fakenect,
    /// A kinectd MCAP recording (OUTPUT is the .mcap file), with the true depth on
    /// /groundtruth/depth and the scene in the metadata.
    Mcap,
}

pub fn sim(args: SimArgs) -> CliResult {
    // Ctrl-C ends the job without leaving a half-written output.
    let stop = crate::stop::StopSignal::on_termination_signals()?;
    let bar = progress_bar(Some(args.frames), "rendering");
    let with_truth = !args.without_ground_truth;
    let format =
        args.format
            .unwrap_or(match args.output.extension().is_some_and(|e| e == "mcap") {
                true => SimFormat::Mcap,
                false => SimFormat::Fakenect,
            });
    let summary = match format {
        SimFormat::Fakenect => crate::sim::simulate_to_fakenect(
            &args.scene,
            args.frames,
            &args.output,
            args.force,
            with_truth,
            |n| {
                bar.set_position(n);
                stop.progress()
            },
        )?,
        SimFormat::Mcap => {
            if args.without_ground_truth {
                return Err("--without-ground-truth applies to fakenect output; an MCAP simulation carries its ground truth on /groundtruth/depth".into());
            }
            crate::sim::simulate_to_mcap(
                &args.scene,
                args.frames,
                &args.output,
                args.force,
                RecordedProducts::chosen(args.products, 4),
                |n| {
                    bar.set_position(n);
                    stop.progress()
                },
            )?
        }
    };
    bar.finish_and_clear();
    outln!(
        "wrote {} frames to {} ({:.1} % valid depth)",
        summary.frames,
        summary.output.display(),
        100.0 * summary.valid_depth_fraction,
    );
    if with_truth {
        match format {
            SimFormat::Fakenect => outln!(
                "ground truth in {}",
                summary.output.join("groundtruth").display()
            ),
            SimFormat::Mcap => outln!(
                "ground truth on {}",
                crate::channels::schema::TOPIC_GROUND_TRUTH_DEPTH
            ),
        }
    }
    Ok(Outcome::Done)
}
