//! `robot-daemon simulate` as a user runs it: the JSON it prints, the files
//! it writes, and what it says about a bad scenario file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scenarios() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../sim-robot/scenarios")
}

fn simulate(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_robot-daemon"))
        .arg("simulate")
        .args(args)
        .output()
        .expect("the binary runs")
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn prints_every_metric_and_writes_trace_and_plot() {
    let dir = tempfile::tempdir().expect("temp dir");
    let trace = dir.path().join("run.csv");
    let plot = dir.path().join("run.svg");
    let scenario = scenarios().join("fig11.toml");
    let out = simulate(&[
        "--scenario",
        path_str(&scenario),
        "--method",
        "collision-vector",
        "--profile",
        "paper",
        "--seed",
        "4",
        "--trace",
        path_str(&trace),
        "--plot",
        path_str(&plot),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    for key in [
        "scenario",
        "method",
        "seed",
        "reached_goal",
        "time_to_goal_s",
        "collisions",
        "min_clearance_m",
        "path_length_m",
        "tracking_rmse_m",
        "stalled",
        "oscillation_index",
        "max_feedback_force",
        "sim_steps",
        "wall_time_ms",
    ] {
        assert!(report.get(key).is_some(), "missing `{key}` in {report}");
    }
    assert_eq!(report["seed"], 4);
    assert_eq!(report["method"], "collision-vector");

    let csv = std::fs::read_to_string(&trace).expect("trace written");
    let rows = csv.lines().count() as u64;
    assert_eq!(
        rows,
        report["sim_steps"].as_u64().expect("steps") + 1,
        "one row per step plus a header"
    );
    let svg = std::fs::read_to_string(&plot).expect("plot written");
    assert!(svg.contains("<svg"), "not an SVG: {}", &svg[..svg.len().min(80)]);
}

#[test]
fn a_bad_scenario_names_file_line_and_field_and_exits_2() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("broken.toml");
    std::fs::write(
        &file,
        "name = \"broken\"\nduration_s = 10.0\nseed = 1\n\n[robot]\nstart = [0.0, 0.0]\nheading_deg = 0.0\nradius_m = 0.2\nwheel_base_m = 0.35\n\n[operator]\nwaypoints = [[1.0, 0.0]]\nspeed_mps = 0.15\ngoal_tolerance_m = 0.2\n\n[[obstacle]]\ncircle = { center = [2.0, 2.4], radius = -0.3 }\n",
    )
    .expect("write");
    let out = simulate(&["--scenario", path_str(&file)]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("broken.toml"), "{err}");
    assert!(err.contains(":17"), "line 17 expected: {err}");
    assert!(err.contains("radius"), "{err}");
    assert!(out.stdout.is_empty(), "no report for a bad file");
}

#[test]
fn a_missing_file_and_an_unknown_method_are_clear_errors() {
    let out = simulate(&["--scenario", "/nonexistent/x.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.toml"));
    let scenario = scenarios().join("fig11.toml");
    let out = simulate(&["--scenario", path_str(&scenario), "--method", "vfh"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("collision-vector"),
        "lists the methods"
    );
}

#[test]
fn speed_overrides_the_scripted_operator() {
    let scenario = scenarios().join("fig12.toml");
    let out = simulate(&["--scenario", path_str(&scenario), "--speed", "0.45"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let fast: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(fast["speed_mps"], 0.45);
    let out = simulate(&["--scenario", path_str(&scenario)]);
    let slow: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(slow["speed_mps"], 0.15, "the scenario's own speed");
    let t = |r: &serde_json::Value| r["time_to_goal_s"].as_f64().expect("both arrive");
    assert!(
        t(&fast) < 0.6 * t(&slow),
        "3× the speed: {} s against {} s",
        t(&fast),
        t(&slow)
    );
    let out = simulate(&["--scenario", path_str(&scenario), "--speed", "-1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("speed"));
}

#[test]
fn compare_prints_a_row_per_scenario_and_method_and_the_speed_table() {
    let dir = tempfile::tempdir().expect("temp dir");
    let folder = dir.path().join("scenarios");
    std::fs::create_dir(&folder).expect("mkdir");
    std::fs::copy(scenarios().join("fig11.toml"), folder.join("fig11.toml")).expect("copy");
    std::fs::copy(scenarios().join("fig12.toml"), folder.join("fig12.toml")).expect("copy");
    let plots = dir.path().join("plots");
    let out = Command::new(env!("CARGO_BIN_EXE_robot-daemon"))
        .args(["compare", "--seeds", "1", "--speeds", "0.15,0.6", "--profile", "paper"])
        .args(["--scenarios", path_str(&folder), "--plots", path_str(&plots)])
        .output()
        .expect("the binary runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for method in ["collision-vector", "distance-rate", "conventional", "potential-field"] {
        assert_eq!(
            text.matches(&format!("| {method} |")).count(),
            3,
            "two scenario rows and a speed row: {text}"
        );
    }
    assert!(text.contains("| method | 0.15 m/s | 0.6 m/s |"), "{text}");
    assert!(plots.join("fig11-collision-vector.svg").exists());
    assert!(plots.join("fig12-potential-field.svg").exists());

    let out = Command::new(env!("CARGO_BIN_EXE_robot-daemon"))
        .args(["compare", "--seeds", "0"])
        .output()
        .expect("the binary runs");
    assert!(!out.status.success(), "zero seeds is refused");
}
