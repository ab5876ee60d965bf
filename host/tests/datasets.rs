//! The real-data loaders on small files each test writes in that layout, tuple
//! selection from poses, and `corrdepth import` end to end.

use corrdepth_host::datasets::tuples::pose_distance;
use corrdepth_host::datasets::{
    detect, import, open_scene, pose_from_quaternion, read_frames, select_tuples, Format,
    Selection, Sides,
};
use corrdepth_host::io::{load_view, FrameEntry};
use std::fs;
use std::path::Path;

const W: u32 = 8;
const H: u32 = 6;

fn write_rgb(path: &Path, w: u32, h: u32, value: u8) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::RgbImage::from_pixel(w, h, image::Rgb([value, 2 * value, 3]))
        .save(path)
        .unwrap();
}

/// A 16-bit depth PNG whose pixel (x, y) stores `f(x, y)`.
fn write_depth(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> u16) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| image::Luma([f(x, y)]))
        .save(path)
        .unwrap();
}

fn matrix_text(m: &[[f64; 4]; 4]) -> String {
    m.iter()
        .map(|r| {
            r.iter()
                .map(|v| format!("{v:e}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

fn translation(x: f64, y: f64, z: f64) -> [[f64; 4]; 4] {
    [
        [1.0, 0.0, 0.0, x],
        [0.0, 1.0, 0.0, y],
        [0.0, 0.0, 1.0, z],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

#[test]
fn seven_scenes_reads_frames_intrinsics_and_masks_65535() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for i in 0..3 {
        write_rgb(
            &d.join(format!("frame-{i:06}.color.png")),
            W,
            H,
            10 * i as u8,
        );
        // 1500 mm, with one 65535 and one 0 pixel (both "no value").
        write_depth(
            &d.join(format!("frame-{i:06}.depth.png")),
            W,
            H,
            |x, y| match (x, y) {
                (0, 0) => 65535,
                (1, 0) => 0,
                _ => 1500,
            },
        );
        fs::write(
            d.join(format!("frame-{i:06}.pose.txt")),
            matrix_text(&translation(0.1 * i as f64, 0.0, 0.0)),
        )
        .unwrap();
    }
    fs::write(
        d.join("camera-intrinsics.txt"),
        "5.0e+00 0 4.0\n0 6.0 3.0\n0 0 1\n",
    )
    .unwrap();
    assert_eq!(detect(d), Some(Format::SevenScenes));
    let frames = read_frames(Format::SevenScenes, d).unwrap().frames;
    assert_eq!(frames.len(), 3);
    assert_eq!(frames[1].k, [5.0, 6.0, 4.0, 3.0]);
    assert!((frames[2].pose[0][3] - 0.2).abs() < 1e-12);
    let m = import(
        Format::SevenScenes,
        d,
        &Selection {
            every: 1,
            back: vec![1, 2],
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(m.tuples.len(), 1, "only frame 2 has two earlier frames");
    let v = load_view(&m, Path::new("/nonexistent"), m.tuples[0].reference).unwrap();
    let depth = v.depth.unwrap();
    assert_eq!(depth[0], 0.0, "65535 is no value");
    assert_eq!(depth[1], 0.0, "0 is no value");
    assert!((depth[2] - 1.5).abs() < 1e-6);
}

#[test]
fn tum_associates_timestamps_and_converts_quaternions() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    write_rgb(&d.join("rgb/1.000.png"), W, H, 1);
    write_rgb(&d.join("rgb/2.000.png"), W, H, 2);
    write_rgb(&d.join("rgb/3.000.png"), W, H, 3);
    write_depth(&d.join("depth/1.010.png"), W, H, |_, _| 5000);
    write_depth(&d.join("depth/2.005.png"), W, H, |_, _| 10000);
    fs::write(
        d.join("rgb.txt"),
        "# colour\n1.000 rgb/1.000.png\n2.000 rgb/2.000.png\n3.000 rgb/3.000.png\n",
    )
    .unwrap();
    fs::write(
        d.join("depth.txt"),
        "# depth\n1.010 depth/1.010.png\n2.005 depth/2.005.png\n",
    )
    .unwrap();
    // 90 degrees about z: (qx, qy, qz, qw) = (0, 0, sin 45, cos 45).
    let s = std::f64::consts::FRAC_1_SQRT_2;
    fs::write(
        d.join("groundtruth.txt"),
        format!("# t tx ty tz qx qy qz qw\n0.995 1 2 3 0 0 {s} {s}\n2.001 0 0 0 0 0 0 1\n3.001 0 0 0 0 0 0 1\n"),
    )
    .unwrap();
    assert_eq!(detect(d), Some(Format::Tum));
    let frames = read_frames(Format::Tum, d).unwrap().frames;
    // Frame 3 has no depth within 0.02 s: skipped.
    assert_eq!(frames.len(), 2);
    let r = frames[0].pose;
    let expect = [
        [0.0, -1.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 2.0],
        [0.0, 0.0, 1.0, 3.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for i in 0..4 {
        for j in 0..4 {
            assert!((r[i][j] - expect[i][j]).abs() < 1e-12, "{r:?}");
        }
    }
    assert!((frames[1].depth_scale - 1.0 / 5000.0).abs() < 1e-15);
    let m = import(
        Format::Tum,
        d,
        &Selection {
            every: 1,
            back: vec![1],
            ..Default::default()
        },
    )
    .unwrap();
    let v = load_view(&m, d, m.tuples[0].reference).unwrap();
    assert!(
        v.depth.unwrap().iter().all(|&z| (z - 2.0).abs() < 1e-6),
        "10000 / 5000 = 2 m"
    );
}

#[test]
fn scannet_resamples_depth_onto_the_colour_grid_and_skips_lost_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // Colour 16x12 with f = 10, depth 8x6 with f = 5: the same camera at half size.
    fs::create_dir_all(d.join("intrinsic")).unwrap();
    fs::write(
        d.join("intrinsic/intrinsic_color.txt"),
        "10 0 7.5 0\n0 10 5.5 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    fs::write(
        d.join("intrinsic/intrinsic_depth.txt"),
        "5 0 3.5 0\n0 5 2.5 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    fs::create_dir_all(d.join("pose")).unwrap();
    for i in 0..3u32 {
        write_rgb(&d.join(format!("color/{i}.jpg")), 16, 12, 50);
        // Depth in mm encodes the depth column: 1000 + 100 x.
        write_depth(&d.join(format!("depth/{i}.png")), 8, 6, |x, _| {
            1000 + 100 * x as u16
        });
        let pose = if i == 1 {
            "-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n"
                .to_string()
        } else {
            matrix_text(&translation(0.0, 0.0, 0.1 * i as f64))
        };
        fs::write(d.join(format!("pose/{i}.txt")), pose).unwrap();
    }
    // A tenth frame sorts after 2 numerically (not "10" < "2").
    write_rgb(&d.join("color/10.jpg"), 16, 12, 50);
    write_depth(&d.join("depth/10.png"), 8, 6, |_, _| 1000);
    fs::write(
        d.join("pose/10.txt"),
        matrix_text(&translation(0.0, 0.0, 1.0)),
    )
    .unwrap();
    assert_eq!(detect(d), Some(Format::ScanNet));
    let frames = read_frames(Format::ScanNet, d).unwrap().frames;
    assert_eq!(frames.len(), 3, "frame 1's pose is -inf");
    assert!(frames[2].image.ends_with("10.jpg"));
    assert_eq!(frames[0].depth_k, Some([5.0, 5.0, 3.5, 2.5]));
    let m = import(
        Format::ScanNet,
        d,
        &Selection {
            every: 1,
            back: vec![1],
            ..Default::default()
        },
    )
    .unwrap();
    let v = load_view(&m, d, 0).unwrap();
    assert_eq!((v.width, v.height), (16, 12));
    let depth = v.depth.unwrap();
    // Colour pixel u maps to depth column (u - 7.5) / 10 * 5 + 3.5 = u / 2 - 0.25,
    // rounded: u = 4 -> 1.75 -> column 2 -> 1.2 m; u = 15 -> 7.25 -> column 7 -> 1.7 m.
    assert!((depth[4] - 1.2).abs() < 1e-6, "{}", depth[4]);
    assert!((depth[15] - 1.7).abs() < 1e-6, "{}", depth[15]);
}

#[test]
fn redwood_reads_the_log_and_open3d_intrinsics() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let mut log = String::new();
    for i in 0..4u32 {
        write_rgb(&d.join(format!("image/{i:05}.jpg")), W, H, 9);
        write_depth(&d.join(format!("depth/{i:05}.png")), W, H, |_, _| 2500);
        log += &format!("{i} {i} {}\n", i + 1);
        log += &matrix_text(&translation(0.05 * i as f64, 0.0, 0.0));
    }
    fs::write(d.join("trajectory.log"), log).unwrap();
    fs::write(
        d.join("camera.json"),
        r#"{"width": 8, "height": 6, "intrinsic_matrix": [7.0, 0, 0, 0, 8.0, 0, 3.5, 2.5, 1]}"#,
    )
    .unwrap();
    assert_eq!(detect(d), Some(Format::Redwood));
    let frames = read_frames(Format::Redwood, d).unwrap().frames;
    assert_eq!(frames.len(), 4);
    assert_eq!(
        frames[0].k,
        [7.0, 8.0, 3.5, 2.5],
        "column-major: cx, cy at 6 and 7"
    );
    assert!((frames[3].pose[0][3] - 0.15).abs() < 1e-12);
    // A log with a broken entry names the file.
    fs::write(d.join("trajectory.log"), "0 0 1\n1 0 0\n").unwrap();
    let e = read_frames(Format::Redwood, d).unwrap_err();
    assert!(format!("{e:#}").contains("trajectory.log"), "{e:#}");
}

fn frame_at(x: f64, yaw_degrees: f64) -> FrameEntry {
    let (s, c) = yaw_degrees.to_radians().sin_cos();
    FrameEntry {
        image: "x.png".into(),
        depth: Some("x.png".into()),
        depth_scale: 0.001,
        depth_invalid: None,
        depth_k: None,
        depth_from_disparity: None,
        depth_range: None,
        k: [1.0, 1.0, 0.0, 0.0],
        pose: [
            [c, 0.0, s, x],
            [0.0, 1.0, 0.0, 0.0],
            [-s, 0.0, c, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
    }
}

#[test]
fn tuples_follow_offsets_ranges_and_pose_thresholds() {
    // 100 frames 1 cm apart along x; frames 60.. turn by 1 degree per frame.
    let frames: Vec<FrameEntry> = (0..100)
        .map(|i| frame_at(0.01 * i as f64, if i >= 60 { (i - 59) as f64 } else { 0.0 }))
        .collect();
    let (d, a) = pose_distance(&frames[70].pose, &frames[60].pose);
    assert!(
        (d - 0.1).abs() < 1e-12 && (a - 10.0).abs() < 1e-9,
        "{d} {a}"
    );
    // The held-out rule of the real-data splits: references every 10th from the range
    // start whose sources 10 and 20 back stay in the range.
    let sel = Selection {
        frames: Some((30, 79)),
        every: 10,
        back: vec![10, 20],
        ..Default::default()
    };
    let t = select_tuples(&frames, &sel).unwrap();
    let refs: Vec<usize> = t.iter().map(|t| t.reference).collect();
    assert_eq!(refs, vec![50, 60, 70]);
    assert_eq!(t[0].sources, vec![40, 30]);
    // Pose-based: 5-20 cm, earlier, at most 5 degrees, two sources 5 cm apart.
    let sel = Selection {
        frames: None,
        every: 25,
        back: vec![],
        baseline: (0.05, 0.2),
        max_rotation: 5.0,
        sides: Sides::Earlier,
        sources: 2,
        repeat_sources: false,
    };
    for t in select_tuples(&frames, &sel).unwrap() {
        for &s in &t.sources {
            let (d, a) = pose_distance(&frames[t.reference].pose, &frames[s].pose);
            assert!(
                s < t.reference && (0.05 - 1e-9..=0.2 + 1e-9).contains(&d) && a <= 5.0 + 1e-9,
                "{t:?}"
            );
        }
        let (between, _) = pose_distance(&frames[t.sources[0]].pose, &frames[t.sources[1]].pose);
        assert!(between >= 0.05 - 1e-9, "{t:?}");
    }
    // Frame 0 has no earlier frame; frame 75 is turned 16 degrees from frame 59 and
    // has earlier frames within 5 degrees only from 70 on (5 cm or less): no tuple.
    let refs: Vec<usize> = select_tuples(&frames, &sel)
        .unwrap()
        .iter()
        .map(|t| t.reference)
        .collect();
    assert_eq!(refs, vec![25, 50]);
    // Both sides: frame 0 gets later sources.
    let both = Selection {
        sides: Sides::Both,
        ..sel
    };
    assert_eq!(select_tuples(&frames, &both).unwrap()[0].reference, 0);
}

#[test]
fn quaternion_poses_are_rotations_and_bad_ones_are_errors() {
    let p = pose_from_quaternion([0.0; 3], [0.1, -0.3, 0.2, 0.9]).unwrap();
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| p[k][i] * p[k][j]).sum();
            assert!((dot - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
        }
    }
    assert!(pose_from_quaternion([0.0; 3], [0.0; 4]).is_err());
    assert!(pose_from_quaternion([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_err());
}

#[test]
fn open_scene_says_what_a_folder_is_not() {
    let tmp = tempfile::tempdir().unwrap();
    let e = open_scene(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("not a dataset folder of a known layout (7scenes, tum, scannet, redwood, slambook, middlebury or demon)"),
        "{e}"
    );
    let e = open_scene(&tmp.path().join("missing"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("does not exist"), "{e}");
}

#[test]
fn slambook_reads_pgm_depth_and_quaternion_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let mut poses = String::new();
    for i in 1..=3u32 {
        write_rgb(&d.join(format!("color/{i}.png")), W, H, 7);
        // 16-bit binary PGM, big-endian: 1234 mm everywhere but a 0 (no value).
        let mut pgm = format!("P5\n{W} {H}\n65535\n").into_bytes();
        for p in 0..W * H {
            pgm.extend_from_slice(&(if p == 0 { 0u16 } else { 1234 }).to_be_bytes());
        }
        fs::create_dir_all(d.join("depth")).unwrap();
        fs::write(d.join(format!("depth/{i}.pgm")), pgm).unwrap();
        poses += &format!("{} 0 0 0 0 0 1\n", 0.1 * i as f64);
    }
    fs::write(d.join("pose.txt"), poses).unwrap();
    assert_eq!(detect(d), Some(Format::Slambook));
    let m = import(
        Format::Slambook,
        d,
        &Selection {
            every: 1,
            back: vec![1, 2],
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(m.frames[0].k, corrdepth_host::datasets::slambook::DEFAULT_K);
    let v = load_view(&m, d, m.tuples[0].reference).unwrap();
    let depth = v.depth.unwrap();
    assert_eq!(depth[0], 0.0);
    assert!((depth[1] - 1.234).abs() < 1e-6);
    assert!((v.pose[0][3] - 0.3).abs() < 1e-12);
}

#[test]
fn middlebury_pairs_turn_disparity_into_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    write_rgb(&d.join("im0.png"), W, H, 5);
    write_rgb(&d.join("im1.png"), W, H, 6);
    fs::write(d.join("calib.txt"), "cam0=[100 0 3.5; 0 100 2.5; 0 0 1]\ncam1=[100 0 3.5; 0 100 2.5; 0 0 1]\ndoffs=2\nbaseline=60\nwidth=8\nheight=6\n").unwrap();
    // PFM, little-endian, rows bottom to top: the bottom row (stored first) has
    // disparity 10, the others 4, and one pixel inf (no value).
    let mut pfm = format!("Pf\n{W} {H}\n-1\n").into_bytes();
    for row in 0..H {
        for col in 0..W {
            let v = if row == 0 {
                10.0f32
            } else if (row, col) == (H - 1, 0) {
                f32::INFINITY
            } else {
                4.0
            };
            pfm.extend_from_slice(&v.to_le_bytes());
        }
    }
    fs::write(d.join("disp0.pfm"), pfm).unwrap();
    assert_eq!(detect(d), Some(Format::Middlebury));
    let sel = Selection {
        every: 1,
        sides: Sides::Both,
        baseline: (0.0, 1.0),
        sources: 2,
        repeat_sources: true,
        ..Default::default()
    };
    let m = import(Format::Middlebury, d, &sel).unwrap();
    assert_eq!(m.tuples[0].sources, vec![1, 1], "one source used twice");
    assert!((m.frames[1].pose[0][3] - 0.06).abs() < 1e-12);
    let depth = load_view(&m, d, 0).unwrap().depth.unwrap();
    // depth = f b / (d + doffs) = 100 * 0.06 / (d + 2): top-left (stored last) is inf.
    assert_eq!(depth[0], 0.0);
    assert!((depth[1] - 1.0).abs() < 1e-6, "{}", depth[1]);
    let bottom = ((H - 1) * W) as usize;
    assert!((depth[bottom] - 0.5).abs() < 1e-6, "{}", depth[bottom]);
}

/// Writes 7-Scenes frame `n` with the files `kinds` names ("color", "depth", "pose").
fn seven_scenes_frame(d: &Path, n: u64, kinds: &[&str]) {
    let stem = format!("frame-{n:06}");
    if kinds.contains(&"color") {
        write_rgb(&d.join(format!("{stem}.color.jpg")), W, H, (n % 200) as u8);
    }
    if kinds.contains(&"depth") {
        write_depth(&d.join(format!("{stem}.depth.png")), W, H, |_, _| {
            1000 + n as u16
        });
    }
    if kinds.contains(&"pose") {
        let pose = translation(0.01 * n as f64, 0.0, 0.0);
        fs::write(d.join(format!("{stem}.pose.txt")), matrix_text(&pose)).unwrap();
    }
}

#[test]
fn seven_scenes_takes_any_numbering_and_reports_incomplete_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let all = ["color", "depth", "pose"];
    // Numbers from 935 in steps of 1 and 2, as SUN3D exports them.
    for n in [935, 936, 938, 940, 941, 943, 1001] {
        seven_scenes_frame(d, n, &all);
    }
    seven_scenes_frame(d, 937, &["color", "depth"]); // no pose
    seven_scenes_frame(d, 939, &["depth", "pose"]); // no colour
    seven_scenes_frame(d, 942, &["color", "pose"]); // no depth: kept
    fs::write(
        d.join("frame-000944.pose.txt"),
        "nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    write_rgb(&d.join("frame-000944.color.jpg"), W, H, 9);
    assert_eq!(
        detect(d),
        Some(Format::SevenScenes),
        "no frame-000000 needed"
    );
    let loaded = read_frames(Format::SevenScenes, d).unwrap();
    let numbers: Vec<f64> = loaded
        .frames
        .iter()
        .map(|f| (f.pose[0][3] * 100.0).round())
        .collect();
    assert_eq!(
        numbers,
        [935.0, 936.0, 938.0, 940.0, 941.0, 942.0, 943.0, 1001.0],
        "in number order, past every gap and every incomplete frame"
    );
    assert!(loaded.frames[5].depth.is_none(), "frame 942 has no depth");
    let skipped: Vec<(&str, &str)> = loaded
        .skipped
        .iter()
        .map(|s| (s.frame.as_str(), s.reason.as_str()))
        .collect();
    assert_eq!(skipped.len(), 3, "{skipped:?}");
    assert_eq!(skipped[0].0, "frame-000937");
    assert!(skipped[0].1.contains("no pose"));
    assert_eq!(skipped[1].0, "frame-000939");
    assert!(skipped[1].1.contains("no colour"));
    assert_eq!(skipped[2].0, "frame-000944");
    assert!(skipped[2].1.contains("non-finite"));
    // The import lists them in the manifest; --back counts positions in number order.
    let m = import(
        Format::SevenScenes,
        d,
        &Selection {
            every: 1,
            back: vec![1],
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(m.skipped, loaded.skipped);
    // Eight frames, each but the first a reference, except 942 (no ground truth).
    assert_eq!(m.tuples.len(), 6);
    let text = serde_json::to_string(&m).unwrap();
    assert!(text.contains("frame-000937"), "{text}");
}

#[test]
fn seven_scenes_refuses_a_pose_that_is_not_rigid() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    seven_scenes_frame(d, 3, &["color", "depth", "pose"]);
    seven_scenes_frame(d, 5, &["color", "depth"]);
    // A rotation scaled by 1.01: finite, but not a rigid motion.
    fs::write(
        d.join("frame-000005.pose.txt"),
        "1.01 0 0 0\n0 1.01 0 0\n0 0 1.01 0\n0 0 0 1\n",
    )
    .unwrap();
    let e = format!("{:#}", read_frames(Format::SevenScenes, d).unwrap_err());
    assert!(
        e.contains("frame-000005.pose.txt") && e.contains("not rigid"),
        "{e}"
    );
    // A skewed K is refused too (the manifest holds fx, fy, cx, cy only).
    fs::write(
        d.join("frame-000005.pose.txt"),
        matrix_text(&translation(0.0, 0.0, 0.0)),
    )
    .unwrap();
    fs::write(d.join("camera-intrinsics.txt"), "5 0.5 4\n0 6 3\n0 0 1\n").unwrap();
    let e = format!("{:#}", read_frames(Format::SevenScenes, d).unwrap_err());
    assert!(e.contains("skew"), "{e}");
}
