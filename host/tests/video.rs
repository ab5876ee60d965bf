//! `corrdepth video` end to end on a synthetic sequence the test makes: every
//! output file, the streamed depth equal byte for byte to the one-shot run
//! (`--no-cache`), and the manifest that `corrdepth fuse` reads.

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

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn video_streams_every_frame_and_matches_the_one_shot_run() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = dir.path().join("scenes");
    corrdepth(&[
        "synth",
        "--out",
        path(&scenes),
        "--seed",
        "5",
        "--sources",
        "4",
        "--supersample",
        "1",
    ]);
    let scene = scenes.join("scene_000005");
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
            &["video", "--scene", path(&scene), "--out", path(&cached)][..],
            &common,
        ]
        .concat(),
    );
    assert!(printed.contains("3 of 5 frames estimated"), "{printed}");
    corrdepth(
        &[
            &[
                "video",
                "--scene",
                path(&scene),
                "--out",
                path(&fresh),
                "--no-cache",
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
            cached.join(format!("{stem}.color.png")).is_file(),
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
