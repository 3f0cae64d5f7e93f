//! `cargo bench`: the per-stage benchmarks of `kinectd bench`, in the same RESULT format.

fn main() {
    let iterations = std::env::var("KINECTD_BENCH_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    println!("# cargo bench: 640x480, one thread, {iterations} runs per stage");
    let kernel = kinectd::process::kernel::Kernel::detect();
    println!("# per-pixel kernels: {}", kernel.name());
    kinectd::bench::run(iterations, None, kernel, |t| {
        println!("{}", t.result_line())
    })
    .expect("the detected kernel runs here");
}
