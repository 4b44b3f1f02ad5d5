//! `configs/controller.toml` parses as `ControllerConfig` and states exactly the defaults, as its
//! header claims.

use shared::config::ControllerConfig;

#[test]
fn shipped_config_parses_and_equals_the_defaults() {
    let path = shared::workspace_root().join("configs/controller.toml");
    let cfg: ControllerConfig = shared::config::load(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cfg, ControllerConfig::default());
}

#[test]
fn bad_safety_value_names_field_and_line() {
    let e = shared::config::parse::<ControllerConfig>(
        "[safety]\napproach_axis_tool = [0.0, 0.0, 2.0]\n",
        "c.toml",
    )
    .unwrap_err();
    assert_eq!(e.field.as_deref(), Some("safety.approach_axis_tool"), "{e}");
    assert_eq!(e.location.map(|l| l.0), Some(2), "{e}");
}
