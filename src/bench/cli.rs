//! `kinectd bench`: the per-frame stages, the live stream (`--live`) and the fleet (`--fleet`).

use crate::console::{outln, CliResult, Usage, NO_ZENOH};
use crate::errors::Outcome;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Timed runs per stage.
    #[arg(long, value_name = "N", default_value_t = 300)]
    pub iterations: usize,
    /// Only the stages whose name contains this text (e.g. "chain", "demosaic").
    #[arg(long, value_name = "TEXT")]
    pub only: Option<String>,
    /// Per-pixel kernels to time: the portable code, AVX2 or AVX-512 (all give the same
    /// results). The fastest this CPU runs unless told.
    #[arg(long, value_name = "KERNEL")]
    pub kernel: Option<crate::process::kernel::Kernel>,
    /// Instead of the stages: the live stream's cost, each beside its floor in the same run
    /// (a bare server sending the same bytes): cloud latency from capture to a decoded cloud
    /// at a loopback subscriber (p50, p99), CPU of a 30 fps stream with one subscriber and a
    /// raw recording (its CPU also split by thread), captures per second at --rate max
    /// replaying the emulated Kinect's raw recording with one cloud subscriber. Run it from
    /// the repository (it renders config/scenes/desk.toml).
    #[arg(long)]
    pub live: bool,
    /// Instead of the stages: fleets of daemons (--daemons) to one loopback subscriber, on
    /// Zenoh and on the WebSocket stream in the same run: clouds and MB per second in all,
    /// cloud latency from capture to decoded (p50, p99), clouds missed. Each daemon streams
    /// the desk scene from an emulated Kinect at 30 fps. Needs a kinectd built with
    /// `--features zenoh`; run it from the repository.
    #[arg(hide = NO_ZENOH, long, conflicts_with = "live")]
    pub fleet: bool,
    /// With --fleet: the fleet sizes, comma-separated.
    #[arg(hide = NO_ZENOH, long, value_name = "N,N,…", value_delimiter = ',', default_value = "1,2,4", value_parser = clap::value_parser!(u16).range(1..=16))]
    pub daemons: Vec<u16>,
    /// With --live or --fleet: seconds per measurement.
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub seconds: f64,
}

#[cfg(feature = "zenoh")]
pub fn bench_fleet(args: &BenchArgs) -> CliResult {
    outln!(
        "# kinectd {} fleet bench: {} s per measurement, loopback, full /kinect/points",
        env!("CARGO_PKG_VERSION"),
        args.seconds
    );
    let exe = crate::bench::live::this_executable()?;
    let sizes: Vec<usize> = args.daemons.iter().map(|&n| usize::from(n)).collect();
    crate::bench::fleet::run(&exe, args.seconds, &sizes, |line| outln!("{line}"))?;
    Ok(Outcome::Done)
}

#[cfg(not(feature = "zenoh"))]
pub fn bench_fleet(_: &BenchArgs) -> CliResult {
    Err(crate::pubsub::PubSubError::NotBuilt.into())
}

pub fn bench(args: BenchArgs) -> CliResult {
    use crate::process::kernel::Kernel;
    if args.fleet {
        return bench_fleet(&args);
    }
    if args.live {
        outln!(
            "# kinectd {} live bench: {} s per measurement, loopback",
            env!("CARGO_PKG_VERSION"),
            args.seconds
        );
        let exe = crate::bench::live::this_executable()?;
        crate::bench::live::run(&exe, args.seconds, |line| outln!("{line}"))?;
        return Ok(Outcome::Done);
    }
    let kernel = args.kernel.unwrap_or_else(Kernel::detect);
    // Refused before the header, so a refusal is all the output.
    if !kernel.is_available() {
        return Err(
            Usage(crate::bench::BenchError::KernelUnavailable(kernel.name()).to_string()).into(),
        );
    }
    outln!(
        "# kinectd {} bench: 640x480, one thread, {} runs per stage, {} kernels",
        env!("CARGO_PKG_VERSION"),
        args.iterations,
        kernel.name()
    );
    crate::bench::run(args.iterations, args.only.as_deref(), kernel, |t| {
        outln!("{}", t.result_line())
    })
    .map_err(|e| Usage(e.to_string()))?;
    Ok(Outcome::Done)
}
