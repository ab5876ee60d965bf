//! The `corrdepth` command line end to end: synth, info, estimate, eval, and what
//! happens on bad input (one line on stderr, exit status 1, no output files).

use std::path::Path;
use std::process::Command;

fn corrdepth(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_corrdepth"))
        .args(args)
        .output()
        .expect("run corrdepth");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    if !out.status.success() {
        // The promise: exit status 1 and exactly one line on stderr.
        assert_eq!(out.status.code(), Some(1), "exit status for {args:?}");
        assert_eq!(stderr.lines().count(), 1, "stderr for {args:?}: {stderr}");
        assert!(stderr.starts_with("error:"), "{stderr}");
    }
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr,
    )
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn synth_estimate_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes = tmp.path().join("scenes");
    let (ok, _, err) = corrdepth(&[
        "synth",
        "--out",
        p(&scenes),
        "--seed",
        "5",
        "--count",
        "2",
        "--sources",
        "2",
        "--supersample",
        "1",
    ]);
    assert!(ok, "{err}");
    let out = tmp.path().join("est");
    let (ok, stdout, err) = corrdepth(&[
        "estimate",
        "--scene",
        p(&scenes.join("scene_000005")),
        "--out",
        p(&out),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("UNTRAINED"),
        "no warning for random weights: {err}"
    );
    assert!(stdout.contains("AbsRel"));
    for f in ["depth.png", "depth_color.png", "points.ply", "metrics.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert!(m["final_depth"]["abs_rel"].as_f64().unwrap().is_finite());
    let ply = std::fs::read(out.join("points.ply")).unwrap();
    assert!(ply.starts_with(b"ply\nformat binary_little_endian 1.0\n"));

    let json = tmp.path().join("eval.json");
    let (ok, stdout, err) = corrdepth(&["eval", "--scenes", p(&scenes), "--json", p(&json)]);
    assert!(ok, "{err}");
    // Every tuple of every scene (a synthetic scene has one tuple).
    assert!(stdout.contains("mean of 2 tuples"), "{stdout}");
    let e: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let rows = e["tuples"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1]["scene"], "scene_000006");
    assert_eq!(rows[1]["tuple"], 0);

    let (ok, stdout, _) = corrdepth(&["info", "--spec", "paper"]);
    assert!(ok && stdout.contains("total"));
}

#[test]
fn errors_are_one_line_and_leave_no_files() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    // A scene that does not exist.
    let (ok, _, err) = corrdepth(&[
        "estimate",
        "--scene",
        p(&tmp.path().join("nope")),
        "--out",
        p(&out),
    ]);
    assert!(!ok);
    assert_eq!(
        err.lines().filter(|l| l.starts_with("error:")).count(),
        1,
        "{err}"
    );
    assert!(!out.exists(), "output folder created on failure");
    // A manifest that lies about its frames.
    let scene = tmp.path().join("bad");
    std::fs::create_dir_all(&scene).unwrap();
    std::fs::write(scene.join("manifest.json"), r#"{"version":1,"width":160,"height":128,"frames":[],"tuples":[{"reference":0,"sources":[1]}]}"#).unwrap();
    let (ok, _, err) = corrdepth(&["estimate", "--scene", p(&scene), "--out", p(&out)]);
    assert!(!ok);
    assert!(err.contains("tuple 0 names a frame beyond"), "{err}");
    assert!(!out.exists());
    // Weights that are not weights.
    let junk = tmp.path().join("junk.safetensors");
    std::fs::write(&junk, b"not weights").unwrap();
    let (ok, _, err) = corrdepth(&["eval", "--scenes", p(tmp.path()), "--weights", p(&junk)]);
    assert!(!ok && err.starts_with("error:"), "{err}");
    let (ok, _, err) = corrdepth(&["info", "--spec", "huge"]);
    assert!(!ok && err.contains("unknown spec"), "{err}");
    // Argument errors are one line too (clap's own message), with status 1.
    let (ok, _, err) = corrdepth(&["estimate", "--no-such-flag"]);
    assert!(!ok && err.contains("--no-such-flag"), "{err}");
    // Dataset import: an unknown format, a folder of another layout, and a torch
    // backend in a build without it each say what is wrong.
    let (ok, _, err) = corrdepth(&[
        "import",
        "--format",
        "kitti",
        p(tmp.path()),
        "--out",
        p(&out),
    ]);
    assert!(!ok && err.contains("unknown format `kitti`"), "{err}");
    let (ok, _, err) = corrdepth(&[
        "import",
        "--format",
        "7scenes",
        p(tmp.path()),
        "--out",
        p(&out),
    ]);
    assert!(!ok && err.contains("no frames found"), "{err}");
    assert!(!out.exists());
    if !cfg!(feature = "torch") {
        let run = tmp.path().join("run");
        let (ok, _, err) = corrdepth(&["train", "--out", p(&run), "--backend", "torch"]);
        assert!(!ok && err.contains("--features torch"), "{err}");
    }
    // Random weights with a bad scene: the error alone, no warning line.
    let (ok, _, _) = corrdepth(&["eval", "--scenes", p(&tmp.path().join("missing"))]);
    assert!(!ok);
}
