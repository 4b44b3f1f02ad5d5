//! The `learner` binary runs without LD_LIBRARY_PATH (its rpath finds libtorch).

#[test]
fn doctor_runs_without_ld_library_path() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .arg("doctor")
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("one Adam step ok"), "{stdout}");
}
