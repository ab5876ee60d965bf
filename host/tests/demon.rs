//! `import --format demon` on DeMoN-layout sets the test writes itself: every set
//! name's depth scale and range, world-to-camera poses, repeated sources, and one
//! clear error for each kind of bad input.

use corrdepth_host::datasets::demon::{invert_rigid, DemonOptions, SETS};
use corrdepth_host::datasets::{detect, import_demon, Format, Selection};
use corrdepth_host::io::load_view;
use std::fs;
use std::path::Path;

const W: u32 = 8;
const H: u32 = 6;

/// A rotation about y by `a` radians with translation `t`, as a 3x4 world-to-camera line.
fn pose_line(a: f64, t: [f64; 3]) -> String {
    let (s, c) = a.sin_cos();
    let m = [[c, 0.0, s, t[0]], [0.0, 1.0, 0.0, t[1]], [-s, 0.0, c, t[2]]];
    m.iter()
        .flatten()
        .map(|v| format!("{v:.9e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// One sample folder: images, depth storing `stored` everywhere, K and two poses.
fn write_sample(dir: &Path, stored: u16, k: &str, poses: &str) {
    fs::create_dir_all(dir).unwrap();
    for i in 0..2 {
        image::RgbImage::from_pixel(W, H, image::Rgb([10 * i as u8, 20, 30]))
            .save(dir.join(format!("{i:04}.jpg")))
            .unwrap();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(W, H, image::Luma([stored]))
            .save(dir.join(format!("{i:04}.depth.png")))
            .unwrap();
    }
    fs::write(dir.join("cam.txt"), k).unwrap();
    fs::write(dir.join("poses.txt"), poses).unwrap();
}

const K: &str = "5 0 4\n0 5 3\n0 0 1\n";

fn good_poses() -> String {
    format!(
        "{}\n{}\n",
        pose_line(0.0, [0.0; 3]),
        pose_line(0.1, [-0.2, 0.0, 0.05])
    )
}

fn selection(repeat: bool) -> Selection {
    Selection {
        sources: 2,
        repeat_sources: repeat,
        ..Default::default()
    }
}

#[test]
fn every_set_imports_with_its_scale_range_and_pairs() {
    let tmp = tempfile::tempdir().unwrap();
    for set in SETS {
        let dir = tmp.path().join(set.name);
        for n in 0..3 {
            write_sample(&dir.join(format!("{n:05}")), 1000, K, &good_poses());
        }
        assert_eq!(detect(&dir), Some(Format::Demon));
        let m = import_demon(&dir, &DemonOptions::default(), &selection(true)).unwrap();
        assert_eq!(m.frames.len(), 6, "{}", set.name);
        assert_eq!(m.tuples.len(), 3);
        assert_eq!(m.tuples[1].reference, 2);
        assert_eq!(m.tuples[1].sources, vec![3, 3], "the source given twice");
        let f = &m.frames[0];
        assert_eq!(f.depth_scale, set.depth_scale);
        assert_eq!(f.depth_range, Some(set.depth_range));
        assert_eq!(f.k, [5.0, 5.0, 4.0, 3.0]);
        // Depth 1000 units x scale: inside or outside the set's range.
        let metres = 1000.0 * set.depth_scale;
        let v = load_view(&m, Path::new("/"), 0).unwrap();
        let d = v.depth.unwrap()[0] as f64;
        let inside = (set.depth_range[0]..=set.depth_range[1]).contains(&metres);
        assert_eq!(
            d,
            if inside { (metres as f32) as f64 } else { 0.0 },
            "{}",
            set.name
        );
        let without = import_demon(&dir, &DemonOptions::default(), &selection(false)).unwrap();
        assert_eq!(without.tuples[0].sources, vec![1]);
    }
}

#[test]
fn poses_are_world_to_camera() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sun3d");
    write_sample(&dir.join("00000"), 1500, K, &good_poses());
    let m = import_demon(&dir, &DemonOptions::default(), &selection(false)).unwrap();
    // The source's camera-to-world is the inverse of its world-to-camera line:
    // its centre is -R^T t.
    let (s, c) = 0.1f64.sin_cos();
    let t = [-0.2, 0.0, 0.05];
    let centre = [-(c * t[0] - s * t[2]), 0.0, -(s * t[0] + c * t[2])];
    for (row, want) in m.frames[1].pose.iter().zip(centre) {
        assert!((row[3] - want).abs() < 1e-9, "{:?}", m.frames[1].pose);
    }
    let back = invert_rigid(&m.frames[1].pose);
    assert!((back[0][2] - s).abs() < 1e-9 && (back[0][3] + 0.2).abs() < 1e-9);
    // 1.5 m of sun3d millimetres.
    let v = load_view(&m, Path::new("/"), 0).unwrap();
    assert!((v.depth.unwrap()[5] - 1.5).abs() < 1e-6);
}

#[test]
fn a_folder_of_another_name_needs_its_scale() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("my-pairs");
    write_sample(&dir.join("a"), 700, K, &good_poses());
    let e = import_demon(&dir, &DemonOptions::default(), &selection(false)).unwrap_err();
    assert!(format!("{e:#}").contains("--depth-scale"), "{e:#}");
    let options = DemonOptions {
        depth_scale: Some(0.01),
        depth_range: Some([1.0, 10.0]),
    };
    let m = import_demon(&dir, &options, &selection(false)).unwrap();
    assert_eq!(m.frames[0].depth_range, Some([1.0, 10.0]));
    let v = load_view(&m, Path::new("/"), 0).unwrap();
    assert!((v.depth.unwrap()[0] - 7.0).abs() < 1e-6);
}

/// DPSNet's own files: f32 metres in `NNNN.npy` instead of the 16-bit PNGs.
#[test]
fn dpsnet_npy_depth_is_read_in_metres() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mvs");
    let sample = dir.join("00000");
    write_sample(&sample, 1000, K, &good_poses());
    let metres: Vec<f32> = (0..W * H).map(|i| 2.0 + i as f32 * 0.25).collect();
    for i in 0..2 {
        fs::remove_file(sample.join(format!("{i:04}.depth.png"))).unwrap();
        let npy = corrdepth_host::io::npy_f32(H as usize, W as usize, &metres);
        fs::write(sample.join(format!("{i:04}.npy")), npy).unwrap();
    }
    let m = import_demon(&dir, &DemonOptions::default(), &selection(false)).unwrap();
    assert_eq!(m.frames[0].depth_scale, 1.0);
    let depth = load_view(&m, Path::new("/"), 0).unwrap().depth.unwrap();
    // Inside mvs's 0.5-32 m range, each value as written.
    assert_eq!(depth, metres);
    fs::remove_file(sample.join("0001.npy")).unwrap();
    let e = import_demon(&dir, &DemonOptions::default(), &selection(false)).unwrap_err();
    assert!(format!("{e:#}").contains("missing depth"), "{e:#}");
}

/// The error of importing a sun3d set whose one sample is written by `damage`.
fn error_of(damage: impl Fn(&Path)) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sun3d");
    let sample = dir.join("00000");
    write_sample(&sample, 1000, K, &good_poses());
    damage(&sample);
    let e = import_demon(&dir, &DemonOptions::default(), &selection(false)).unwrap_err();
    format!("{e:#}")
}

#[test]
fn bad_input_gets_one_clear_error() {
    let e = error_of(|s| fs::remove_file(s.join("0001.jpg")).unwrap());
    assert!(e.contains("missing image") && e.contains("0001.jpg"), "{e}");
    let e = error_of(|s| fs::remove_file(s.join("0000.depth.png")).unwrap());
    assert!(e.contains("missing depth"), "{e}");
    let e = error_of(|s| fs::remove_file(s.join("cam.txt")).unwrap());
    assert!(e.contains("cam.txt"), "{e}");
    let e = error_of(|s| fs::remove_file(s.join("poses.txt")).unwrap());
    assert!(e.contains("poses.txt"), "{e}");
    let e = error_of(|s| fs::write(s.join("cam.txt"), "-5 0 4\n0 5 3\n0 0 1\n").unwrap());
    assert!(e.contains("fx > 0"), "{e}");
    let e = error_of(|s| fs::write(s.join("cam.txt"), "5 0.2 4\n0 5 3\n0 0 1\n").unwrap());
    assert!(e.contains("skew"), "{e}");
    // A rotation scaled by 2 and a reflection: not rigid.
    let scaled = "2 0 0 0 0 2 0 0 0 0 2 0\n1 0 0 0 0 1 0 0 0 0 1 0\n";
    let e = error_of(|s| fs::write(s.join("poses.txt"), scaled).unwrap());
    assert!(
        e.contains("not rigid") && e.contains("poses.txt line 1"),
        "{e}"
    );
    let mirrored = "1 0 0 0 0 1 0 0 0 0 1 0\n-1 0 0 0 0 1 0 0 0 0 1 0\n";
    let e = error_of(|s| fs::write(s.join("poses.txt"), mirrored).unwrap());
    assert!(e.contains("not rigid") && e.contains("line 2"), "{e}");
    let one = format!("{}\n", pose_line(0.0, [0.0; 3]));
    let e = error_of(|s| fs::write(s.join("poses.txt"), &one).unwrap());
    assert!(e.contains("expected 2 pose lines"), "{e}");
    let e = error_of(|s| {
        fs::write(
            s.join("poses.txt"),
            "nan 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n",
        )
        .unwrap()
    });
    assert!(e.contains("non-finite"), "{e}");
}
