//! The workspace's integration tests link libtorch through `learner`. `cargo test` puts libtorch's
//! directory on LD_LIBRARY_PATH, which would hide a missing rpath, so the test runs itself again
//! without it: the child only starts if the rpath from `tests/build.rs` finds libtorch.

const CHILD_FLAG: &str = "INSERTION_LIBTORCH_CHILD";

#[test]
fn libtorch_loads_without_ld_library_path() {
    if std::env::var_os(CHILD_FLAG).is_some() {
        let t = tch::Tensor::from_slice(&[1.0f64, 2.0, 3.0]);
        assert_eq!(t.sum(tch::Kind::Double).double_value(&[]), 6.0);
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new(exe)
        .args([
            "--exact",
            "libtorch_loads_without_ld_library_path",
            "--nocapture",
        ])
        .env(CHILD_FLAG, "1")
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "child failed: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}
