//! Sizes no machine holds are refused with a message naming the figure, by every
//! subcommand that builds a batch, before anything is allocated.

use std::process::Command;

use corral_sim::testing::repo_path;

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_corral-server")).args(args).output().expect("runs");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn serve_and_bench_refuse_a_batch_that_cannot_fit() {
    let scenario = repo_path("scenarios/paper-sim.toml");
    for sub in ["serve", "bench"] {
        let (ok, stderr) = run(&[sub, "--scenario", &scenario, "--envs", "10000000"]);
        assert!(!ok, "{sub} accepted 10^7 envs");
        assert!(stderr.contains("num_envs=10000000 needs ") && stderr.contains(" GB of output buffers"), "{sub}: {stderr}");
        assert!(!stderr.contains("panicked") && !stderr.contains("memory allocation"), "{sub}: {stderr}");
    }
}
