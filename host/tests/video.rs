//! `corrdepth video` end to end on a synthetic sequence the test makes: every
//! output file, the streamed depth on two threads per inference equal byte for
//! byte to the one-shot run on one (`--no-cache --threads 1`), and the manifest
//! that `corrdepth fuse` reads.

use std::path::Path;
use std::process::Command;

fn corrdepth(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_corrdepth"))
        .args(args)
        .env_remove("CORRDEPTH_ROOT")
        .output()
        .expect("run corrdepth");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "corrdepth {args:?} failed: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Renders synthetic scene `seed` with `sources` source views under `dir`; its folder.
fn synth(dir: &Path, seed: u64, sources: usize) -> std::path::PathBuf {
    let scenes = dir.join("scenes");
    let (seed_text, sources_text) = (seed.to_string(), sources.to_string());
    corrdepth(&[
        "synth",
        "--out",
        path(&scenes),
        "--seed",
        &seed_text,
        "--sources",
        &sources_text,
        "--supersample",
        "1",
    ]);
    scenes.join(format!("scene_{seed:06}"))
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn video_streams_every_frame_and_matches_the_one_shot_run() {
    let dir = tempfile::tempdir().unwrap();
    let scene = synth(dir.path(), 5, 4);
    let (cached, fresh) = (dir.path().join("cached"), dir.path().join("fresh"));
    // Every frame a keyframe and any source allowed: frames 0 and 1 fill the ring,
    // 2, 3 and 4 are estimated from the two most recent keyframes.
    let common = [
        "--keyframe-baseline",
        "0",
        "--min-source-baseline",
        "0",
        "--keyframes",
        "3",
    ];
    let printed = corrdepth(
        &[
            &[
                "video",
                "--scene",
                path(&scene),
                "--out",
                path(&cached),
                "--threads",
                "2",
            ][..],
            &common,
        ]
        .concat(),
    );
    assert!(printed.contains("3 of 5 frames estimated"), "{printed}");
    assert!(printed.contains("two threads per inference"), "{printed}");
    corrdepth(
        &[
            &[
                "video",
                "--scene",
                path(&scene),
                "--out",
                path(&fresh),
                "--no-cache",
                "--threads",
                "1",
            ][..],
            &common,
        ]
        .concat(),
    );
    for frame in 0..5 {
        let stem = format!("frames/{frame:06}");
        assert!(cached.join(format!("{stem}.png")).is_file());
        let depth = cached.join(format!("{stem}.depth.png"));
        assert_eq!(depth.is_file(), frame >= 2, "{stem}");
        assert_eq!(
            cached.join(format!("{stem}.depth_color.png")).is_file(),
            frame >= 2
        );
        if frame >= 2 {
            let (a, b) = (
                std::fs::read(&depth).unwrap(),
                std::fs::read(fresh.join(format!("{stem}.depth.png"))).unwrap(),
            );
            assert!(
                a == b,
                "{stem}: streamed depth differs from the one-shot run"
            );
        }
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cached.join("manifest.json")).unwrap())
            .unwrap();
    let tuples = manifest["tuples"].as_array().unwrap();
    assert_eq!(tuples.len(), 3);
    assert_eq!(tuples[0]["reference"], 2);
    assert_eq!(tuples[0]["sources"], serde_json::json!([1, 0]));
    assert_eq!(tuples[2]["sources"], serde_json::json!([3, 2]));
    let csv = std::fs::read_to_string(cached.join("metrics.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 5);
    for row in &rows[2..] {
        let abs_rel: f64 = row.split(',').nth(3).unwrap().parse().unwrap();
        assert!(abs_rel.is_finite() && abs_rel < 1.0, "{row}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cached.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["estimated"], 3);
    assert_eq!(summary["keyframes"], 5);
    assert_eq!(summary["threads_per_inference"], 2);
    fuse_compare_and_render(&scene, &cached, dir.path());
}

/// `fuse` of the ground truth and of the estimates, `compare-mesh` and
/// `render-mesh` on them.
fn fuse_compare_and_render(scene: &Path, video: &Path, dir: &Path) {
    let (truth, estimate) = (dir.join("truth.ply"), dir.join("estimate.ply"));
    let picture = dir.join("truth.png");
    let printed = corrdepth(&[
        "fuse",
        "--scene",
        path(scene),
        "--out",
        path(&truth),
        "--voxel",
        "0.05",
        "--picture",
        path(&picture),
    ]);
    assert!(printed.contains("fused 5 frames"), "{printed}");
    let printed = corrdepth(&[
        "fuse",
        "--scene",
        path(video),
        "--out",
        path(&estimate),
        "--voxel",
        "0.05",
    ]);
    assert!(printed.contains("fused 3 frames"), "{printed}");
    assert!(std::fs::read(&picture).unwrap().starts_with(b"\x89PNG"));
    // A mesh against itself: every point matched at distance 0.
    let json = dir.join("self.json");
    // Points 5 cm apart: the meshes are coarse (5 cm voxels), and far from each
    // other, which makes exact nearest-neighbour queries slow in a debug build.
    let coarse = ["--spacing", "0.05", "--json", path(&json)];
    corrdepth(&[&["compare-mesh", path(&truth), path(&truth)][..], &coarse].concat());
    let figures: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(figures["f_score"], 1.0);
    assert_eq!(figures["accuracy_m"], 0.0);
    corrdepth(
        &[
            &["compare-mesh", path(&estimate), path(&truth)][..],
            &coarse,
        ]
        .concat(),
    );
    let figures: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let f = figures["f_score"].as_f64().unwrap();
    let (p, r) = (
        figures["precision"].as_f64().unwrap(),
        figures["recall"].as_f64().unwrap(),
    );
    assert!(
        (0.0..=1.0).contains(&f) && (f - 2.0 * p * r / (p + r).max(1e-12)).abs() < 1e-9,
        "{figures}"
    );
    let both = dir.join("both.png");
    corrdepth(&[
        "render-mesh",
        path(&truth),
        path(&estimate),
        "--out",
        path(&both),
    ]);
    assert!(std::fs::read(&both).unwrap().starts_with(b"\x89PNG"));
}

/// Files under `dir`, relative, sorted (the folder's whole content).
fn listing(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().display().to_string());
            }
        }
    }
    out.sort();
    out
}

/// A run killed mid-sequence (after its second frame), or between the two
/// renames of its commit, leaves the previous output exactly as it was, and the
/// next run replaces it whole: a shorter run leaves no stale frame behind. A
/// folder that is not an earlier video output is never replaced.
#[test]
fn a_killed_video_run_leaves_the_previous_output_whole() {
    let dir = tempfile::tempdir().unwrap();
    let scene = synth(dir.path(), 6, 4);
    let out = dir.path().join("video");
    let flags = [
        "--keyframe-baseline",
        "0",
        "--min-source-baseline",
        "0",
        "--keyframes",
        "3",
    ];
    let run = |extra: &[&str], kill: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_corrdepth"));
        c.args(["video", "--scene", path(&scene), "--out", path(&out)])
            .args(flags)
            .args(extra)
            .env_remove("CORRDEPTH_ROOT");
        match kill {
            Some(k) => c.env("CORRDEPTH_KILL_AT", k),
            None => c.env_remove("CORRDEPTH_KILL_AT"),
        };
        c.output().unwrap().status.success()
    };
    assert!(run(&[], None));
    let before = listing(&out);
    let manifest = std::fs::read(out.join("manifest.json")).unwrap();
    assert!(before.iter().filter(|f| f.starts_with("frames/")).count() >= 5);
    for kill in ["video-frame-2", "video-between-renames"] {
        assert!(!run(&[], Some(kill)), "the kill point {kill} did not fire");
        if kill == "video-between-renames" {
            // The target is set aside; the next run puts it back first.
            assert!(!out.exists());
            assert!(!run(&["--frames", "0..2"], Some("video-frame-1")));
        }
        assert_eq!(listing(&out), before, "after the kill at {kill}");
        assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), manifest);
    }
    // A shorter run replaces the folder whole.
    assert!(run(&["--frames", "0..2"], None));
    let frames = listing(&out)
        .iter()
        .filter(|f| f.starts_with("frames/"))
        .count();
    let listed = std::fs::read_to_string(out.join("manifest.json")).unwrap();
    assert_eq!(listed.matches("\"image\"").count(), 3);
    assert!(frames < before.iter().filter(|f| f.starts_with("frames/")).count());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".video."))
        .collect();
    assert!(leftovers.is_empty(), "staging folders left behind");
    // Not an earlier output: refused, untouched.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let refused = Command::new(env!("CARGO_BIN_EXE_corrdepth"))
        .args(["video", "--scene", path(&scene), "--out", path(&other)])
        .args(flags)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert_eq!(
        std::fs::read_to_string(other.join("notes.txt")).unwrap(),
        "mine"
    );
}

/// `fuse` of frames whose depth is all outside the range gives no surface: an
/// error and no file, not a 0-vertex PLY with exit 0.
#[test]
fn fuse_without_a_surface_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scene = synth(dir.path(), 7, 2);
    let mesh = dir.path().join("mesh.ply");
    let out = Command::new(env!("CARGO_BIN_EXE_corrdepth"))
        .args([
            "fuse",
            "--scene",
            path(&scene),
            "--out",
            path(&mesh),
            "--depth-range",
            "50..60",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "fused nothing with exit 0");
    assert!(stderr.contains("no surface"), "{stderr}");
    assert!(!mesh.exists());
}
