//! The `corrdepth` command line end to end: synth, info, estimate, eval, the
//! shipped weights found from any folder, and what happens on bad input (one line
//! on stderr, exit status 1, no output files).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The files `corrdepth estimate` writes for a scene with ground truth, in the
/// order it stages them.
const ESTIMATE_FILES: [&str; 5] = [
    "depth.png",
    "depth.npy",
    "depth_color.png",
    "points.ply",
    "metrics.json",
];

fn corrdepth(args: &[&str]) -> (bool, String, String) {
    corrdepth_in(None, None, args)
}

/// Runs corrdepth with `args` in the folder `dir` (the test's own current folder
/// when `None`), with `CORRDEPTH_ROOT` set to `root` (removed when `None`).
fn corrdepth_in(dir: Option<&Path>, root: Option<&Path>, args: &[&str]) -> (bool, String, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_corrdepth"));
    command.args(args);
    if let Some(dir) = dir {
        command.current_dir(dir);
    }
    match root {
        Some(root) => command.env("CORRDEPTH_ROOT", root),
        None => command.env_remove("CORRDEPTH_ROOT"),
    };
    let out = command.output().expect("run corrdepth");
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

/// The repository root (where the shipped weights and fixture scenes are).
fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Random (untrained) tiny weights written to `dir`, for the checks that mean to
/// run untrained weights (without --weights a command runs the shipped ones).
fn random_weights(dir: &Path) -> PathBuf {
    let spec = corrdepth_host::weights::spec_by_name("tiny").unwrap();
    let weights = corrdepth_host::weights::Weights::init(&spec, 0).unwrap();
    let path = dir.join("random.safetensors");
    std::fs::write(&path, weights.to_bytes().unwrap()).unwrap();
    path
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `corrdepth estimate --scene SCENE --out OUT --weights WEIGHTS`.
fn estimate_with(scene: &Path, out: &Path, weights: &Path) -> (bool, String, String) {
    corrdepth(&[
        "estimate",
        "--scene",
        p(scene),
        "--out",
        p(out),
        "--weights",
        p(weights),
    ])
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
    let random = random_weights(tmp.path());
    let out = tmp.path().join("est");
    let (ok, stdout, err) = corrdepth(&[
        "estimate",
        "--scene",
        p(&scenes.join("scene_000005")),
        "--out",
        p(&out),
        "--weights",
        p(&random),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("UNTRAINED"),
        "no warning for random weights: {err}"
    );
    assert!(stdout.contains("AbsRel"));
    for f in ESTIMATE_FILES {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert!(m["final_depth"]["abs_rel"].as_f64().unwrap().is_finite());
    let ply = std::fs::read(out.join("points.ply")).unwrap();
    assert!(ply.starts_with(b"ply\nformat binary_little_endian 1.0\n"));

    let json = tmp.path().join("eval.json");
    let (ok, stdout, err) = corrdepth(&[
        "eval",
        "--scenes",
        p(&scenes),
        "--json",
        p(&json),
        "--weights",
        p(&random),
    ]);
    assert!(ok, "{err}");
    // Every tuple of every scene (a synthetic scene has one tuple).
    assert!(stdout.contains("mean of 2 tuples"), "{stdout}");
    let e: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let rows = e["tuples"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1]["scene"], "scene_000006");
    assert_eq!(rows[1]["tuple"], 0);
    // One worker thread gives the same rows, in the same order, as every core
    // (the default above).
    let json2 = tmp.path().join("eval2.json");
    let (ok, _, err) = corrdepth(&[
        "eval",
        "--scenes",
        p(&scenes),
        "--json",
        p(&json2),
        "--weights",
        p(&random),
        "--threads",
        "1",
    ]);
    assert!(ok, "{err}");
    let e2: serde_json::Value = serde_json::from_slice(&std::fs::read(&json2).unwrap()).unwrap();
    assert_eq!(e2["tuples"], e["tuples"]);

    let (ok, stdout, _) = corrdepth(&["info", "--spec", "paper"]);
    assert!(ok && stdout.contains("total"));
}

/// Weights whose output overflows give a non-finite depth: an error and no
/// files, never an all-zero depth.png with exit status 0.
#[test]
fn non_finite_depth_is_an_error_and_writes_nothing() {
    use std::collections::BTreeMap;
    let tmp = tempfile::tempdir().unwrap();
    let spec = corrdepth_host::weights::spec_by_name("tiny").unwrap();
    let w = corrdepth_host::weights::Weights::init(&spec, 0).unwrap();
    let huge: BTreeMap<String, candle_core::Tensor> = w
        .values()
        .into_iter()
        .map(|(name, t)| {
            // The last layer (the full-resolution log-depth head) a million times
            // too large: its output's exp overflows.
            let scale = if name.starts_with("up.s3.head2") {
                1e6
            } else {
                1.0
            };
            (name, (t * scale).unwrap())
        })
        .collect();
    let bad = tmp.path().join("overflowing.safetensors");
    std::fs::write(&bad, w.with_values(&huge).unwrap().to_bytes().unwrap()).unwrap();
    let out = tmp.path().join("out");
    let scene = repository().join("fixtures/scenes/scene_000042");
    let (ok, _, err) = estimate_with(&scene, &out, &bad);
    assert!(!ok, "estimate succeeded with overflowing weights");
    assert!(err.contains("not finite and positive"), "{err}");
    assert!(!out.exists(), "output written for a non-finite depth");
}

/// Degenerate geometry is said, not silently run: a source that is the reference
/// frame, a source camera at the reference's position; a manifest whose size
/// disagrees with its images is an error.
#[test]
fn degenerate_tuples_are_warned_about_and_wrong_sizes_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("scene");
    copy_dir(&repository().join("fixtures/scenes/scene_000042"), &scene);
    let path = scene.join("manifest.json");
    let original: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let mut m = original.clone();
    let reference = m["tuples"][0]["reference"].clone();
    m["tuples"][0]["sources"][0] = reference.clone();
    let second = m["tuples"][0]["sources"][1].as_u64().unwrap() as usize;
    let ref_pose = m["frames"][reference.as_u64().unwrap() as usize]["pose"].clone();
    m["frames"][second]["pose"] = ref_pose;
    std::fs::write(&path, m.to_string()).unwrap();
    let out = tmp.path().join("out");
    let (ok, _, err) = corrdepth(&["estimate", "--scene", p(&scene), "--out", p(&out)]);
    assert!(ok, "{err}");
    assert!(
        err.contains("warning: tuple 0: source 1 is the reference frame itself"),
        "{err}"
    );
    assert!(
        err.contains("source 2") && err.contains("no baseline"),
        "{err}"
    );
    // The manifest says 320x256 for 160x128 images.
    let mut m = original;
    m["width"] = 320.into();
    m["height"] = 256.into();
    std::fs::write(&path, m.to_string()).unwrap();
    let out = tmp.path().join("out2");
    let (ok, _, err) = corrdepth(&["estimate", "--scene", p(&scene), "--out", p(&out)]);
    assert!(
        !ok && err.contains("is 160x128 but the manifest says 320x256"),
        "{err}"
    );
    assert!(!out.exists());
}

/// Copies a folder tree.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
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
    // Missing required arguments are named, with the command's help to read.
    let (ok, _, err) = corrdepth(&["estimate"]);
    assert!(!ok && err.contains("--scene <SCENE> --out <OUT>"), "{err}");
    assert!(err.contains("corrdepth estimate --help"), "{err}");
    // --out naming an existing file.
    let file = tmp.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let scene = repository().join("fixtures/scenes/scene_000042");
    let (ok, _, err) = corrdepth(&["estimate", "--scene", p(&scene), "--out", p(&file)]);
    assert!(!ok && err.contains("is an existing file"), "{err}");
    assert_eq!(std::fs::read(&file).unwrap(), b"x");
    // A core weights file given as float weights gets the flag to use instead.
    let cdw = repository().join("fixtures/weights/tiny-q8.cdw");
    let (ok, _, err) = corrdepth(&[
        "estimate",
        "--scene",
        p(&scene),
        "--out",
        p(&out),
        "--weights",
        p(&cdw),
    ]);
    assert!(!ok && err.contains("--core-weights"), "{err}");
    // A corrupt optimiser state names its file.
    let run = tmp.path().join("run-corrupt");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(
        run.join("weights.safetensors"),
        std::fs::read(random_weights(tmp.path())).unwrap(),
    )
    .unwrap();
    std::fs::write(run.join("optim.safetensors"), b"garbage").unwrap();
    let (ok, _, err) = corrdepth(&["train", "--out", p(&run), "--resume"]);
    assert!(!ok && err.contains("optim.safetensors"), "{err}");
    assert!(!out.exists());
    // A synthetic scene too large to render is an error, not an allocation abort.
    let (ok, _, err) = corrdepth(&["synth", "--out", p(&out), "--width", "200000"]);
    assert!(
        !ok && err.contains("above the largest synthetic scene"),
        "{err}"
    );
    assert!(!out.exists());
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
    // A gapped 7-Scenes folder with a frame lacking its pose: imported, the frame
    // named on stderr; the DeMoN-only flags are refused for other layouts.
    let seq = tmp.path().join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    for n in [935u32, 937, 938, 940] {
        let stem = seq.join(format!("frame-{n:06}"));
        image::RgbImage::from_pixel(8, 6, image::Rgb([n as u8, 1, 2]))
            .save(stem.with_extension("color.png"))
            .unwrap();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(8, 6, image::Luma([1500]))
            .save(stem.with_extension("depth.png"))
            .unwrap();
        if n != 938 {
            let x = f64::from(n - 935) * 0.05;
            let pose = format!("1 0 0 {x}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
            std::fs::write(stem.with_extension("pose.txt"), pose).unwrap();
        }
    }
    let args = [
        "import",
        "--format",
        "7scenes",
        p(&seq),
        "--out",
        p(&out),
        "--every",
        "1",
        "--back",
        "1",
    ];
    let (ok, stdout, err) = corrdepth(&args);
    assert!(ok && stdout.contains("3 frames, 2 tuples"), "{stdout}{err}");
    assert!(
        err.contains("1 frame(s) skipped") && err.contains("frame-000938: no pose"),
        "{err}"
    );
    let (ok, _, err) = corrdepth(&[&args[..], &["--depth-scale", "0.001"]].concat());
    assert!(!ok && err.contains("for --format demon"), "{err}");
    // The manifest's paths are relative to it: data and manifest move together.
    let text = std::fs::read_to_string(out.join("manifest.json")).unwrap();
    assert!(
        text.contains(r#""image": "../seq/frame-000935.color.png""#),
        "{text}"
    );
    assert!(
        text.contains(r#""depth": "../seq/frame-000935.depth.png""#),
        "{text}"
    );
    let moved = tmp.path().join("moved");
    std::fs::create_dir_all(&moved).unwrap();
    std::fs::rename(&seq, moved.join("seq")).unwrap();
    std::fs::rename(&out, moved.join("out")).unwrap();
    let mesh = tmp.path().join("moved.ply");
    // (2 mm voxels: the 8x6 frames see a 2 cm patch at 1.5 m.)
    let (ok, _, err) = corrdepth(&[
        "fuse",
        "--scene",
        p(&moved.join("out")),
        "--out",
        p(&mesh),
        "--voxel",
        "0.002",
        "--truncation",
        "0.008",
    ]);
    assert!(ok && mesh.exists(), "the moved scene: {err}");
    std::fs::rename(moved.join("seq"), &seq).unwrap();
    std::fs::rename(moved.join("out"), &out).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    if !cfg!(feature = "torch") {
        let run = tmp.path().join("run");
        let (ok, _, err) = corrdepth(&["train", "--out", p(&run), "--backend", "torch"]);
        assert!(!ok && err.contains("--features torch"), "{err}");
    }
    // Random weights with a bad scene: the error alone, no warning line.
    let random = random_weights(tmp.path());
    let (ok, _, _) = corrdepth(&[
        "eval",
        "--scenes",
        p(&tmp.path().join("missing")),
        "--weights",
        p(&random),
    ]);
    assert!(!ok);
}

/// Numbers out of range are refused with the flag named, before any work.
#[test]
fn out_of_range_numbers_are_named_or_capped() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let (ok, _, err) = corrdepth(&["train", "--out", p(&run), "--lr", "NaN", "--steps", "1"]);
    assert!(!ok && err.contains("--lr NaN: the learning rate"), "{err}");
    assert!(!run.exists(), "a refused run left {}", run.display());
    let scene = repository().join("fixtures/scenes/scene_000042");
    let mesh = tmp.path().join("mesh.ply");
    for (flag, value, message) in [
        ("--voxel", "-1", "TSDF voxel size is -1"),
        ("--voxel", "NaN", "TSDF voxel size is NaN"),
        ("--truncation", "-0.5", "TSDF truncation is -0.5"),
        ("--depth-range", "0..1e30", "TSDF near depth is 0"),
    ] {
        let (ok, _, err) =
            corrdepth(&["fuse", "--scene", p(&scene), "--out", p(&mesh), flag, value]);
        assert!(!ok && err.contains(message), "{flag} {value}: {err}");
        assert!(!mesh.exists());
    }
    // --resume before the first checkpoint says so (was: weights.safetensors missing).
    let early = tmp.path().join("early");
    std::fs::create_dir_all(&early).unwrap();
    let (ok, _, err) = corrdepth(&["train", "--out", p(&early), "--resume"]);
    assert!(!ok && err.contains("has no checkpoint yet"), "{err}");
    // A fresh run over a folder with only checkpoint.bin names that file.
    std::fs::write(early.join("checkpoint.bin"), b"x").unwrap();
    let (ok, _, err) = corrdepth(&["train", "--out", p(&early)]);
    assert!(!ok && err.contains("checkpoint.bin exists"), "{err}");
    // Two runs on one folder: the second stops at the first one's lock.
    let busy = tmp.path().join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join(".train.lock"), std::process::id().to_string()).unwrap();
    let (ok, _, err) = corrdepth(&["train", "--out", p(&busy), "--steps", "1"]);
    let holder = format!("(process {})", std::process::id());
    assert!(!ok && err.contains(&holder), "{err}");
    // The RAFT baseline: only with --compare, and missing weights say where they come from.
    let (ok, _, err) = corrdepth(&["eval", "--scenes", p(&scene), "--raft", "x.safetensors"]);
    assert!(!ok && err.contains("give --compare OUT too"), "{err}");
    let out = tmp.path().join("compare");
    let missing = tmp.path().join("raft-small.safetensors");
    let (ok, _, err) = corrdepth(&[
        "eval",
        "--scenes",
        p(&scene),
        "--compare",
        p(&out),
        "--raft",
        p(&missing),
    ]);
    assert!(
        !ok && err.contains("./scripts/pretrained writes them"),
        "{err}"
    );
    assert!(!out.exists());
    // More threads than cores run (capped: `worker_threads` in cli/eval.rs).
    let (ok, _, err) = corrdepth(&["eval", "--scenes", p(&scene), "--threads", "4294967295"]);
    assert!(ok, "{err}");
}

#[test]
fn estimate_from_another_folder_uses_the_shipped_weights() {
    // The README's first command, run from a folder outside the repository and with
    // relative output: the shipped (trained) weights are found all the same.
    let tmp = tempfile::tempdir().unwrap();
    let root = repository();
    let scene = root.join("fixtures/scenes/scene_000042");
    let (ok, stdout, err) = corrdepth_in(
        Some(tmp.path()),
        None,
        &["estimate", "--scene", p(&scene), "--out", "est"],
    );
    assert!(ok, "{err}");
    assert!(!err.contains("UNTRAINED"), "random weights used: {err}");
    assert!(stdout.contains("AbsRel"), "{stdout}");
    for f in ESTIMATE_FILES {
        assert!(tmp.path().join("est").join(f).is_file(), "{f} missing");
    }
    // The same depth as with the shipped float and q8 core files named explicitly.
    let explicit = tmp.path().join("explicit");
    let (ok, _, err) = corrdepth_in(
        Some(tmp.path()),
        None,
        &[
            "estimate",
            "--scene",
            p(&scene),
            "--out",
            p(&explicit),
            "--weights",
            p(&root.join("fixtures/weights/tiny.safetensors")),
            "--core-weights",
            p(&root.join("fixtures/weights/tiny-q8.cdw")),
        ],
    );
    assert!(ok, "{err}");
    assert_eq!(
        std::fs::read(tmp.path().join("est/depth.png")).unwrap(),
        std::fs::read(explicit.join("depth.png")).unwrap()
    );
}

#[test]
fn missing_shipped_weights_are_one_error_and_no_files() {
    // CORRDEPTH_ROOT names a project without the shipped weights: an error, never a
    // silent switch to random weights, and nothing written.
    let root = tempfile::tempdir().unwrap();
    let work = tempfile::tempdir().unwrap();
    let scene = repository().join("fixtures/scenes/scene_000042");
    let (ok, _, err) = corrdepth_in(
        Some(work.path()),
        Some(root.path()),
        &["estimate", "--scene", p(&scene), "--out", "est"],
    );
    assert!(!ok);
    assert!(
        err.contains("the shipped weights fixtures/weights/tiny.safetensors are missing under")
            && err.contains("--weights")
            && err.contains("CORRDEPTH_ROOT"),
        "{err}"
    );
    let (ok, _, err) = corrdepth_in(
        Some(work.path()),
        Some(root.path()),
        &["eval", "--scenes", p(&scene), "--json", "eval.json"],
    );
    assert!(!ok && err.contains("are missing under"), "{err}");
    assert_eq!(
        std::fs::read_dir(work.path()).unwrap().count(),
        0,
        "files left behind"
    );
    assert_eq!(
        std::fs::read_dir(root.path()).unwrap().count(),
        0,
        "files left behind"
    );
    // A spec without shipped weights, asked for explicitly, still gets random ones.
    let other = tempfile::tempdir().unwrap();
    let paper = other.path().join("paper.cdw");
    let (ok, _, err) = corrdepth_in(
        Some(work.path()),
        Some(root.path()),
        &[
            "export",
            "--spec",
            "paper",
            "--precision",
            "f32",
            "--out",
            p(&paper),
        ],
    );
    assert!(ok && err.contains("UNTRAINED") && paper.is_file(), "{err}");
}

/// A write that fails part-way (here: the file-size limit of `ulimit -f`, the same
/// `write` error path as a full disk) is one clear error naming the file, and the
/// outputs of the run before stay as they were: the files already staged are
/// removed, nothing is half-replaced, no temporary file is left.
#[cfg(unix)]
#[test]
fn a_failing_write_keeps_the_old_outputs_and_leaves_no_temporary_files() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = repository().join("fixtures/scenes/scene_000042");
    let out = tmp.path().join("out");
    // First run: random weights, so its outputs differ from the shipped weights'.
    let random = random_weights(tmp.path());
    let (ok, _, err) = estimate_with(&scene, &out, &random);
    assert!(ok, "{err}");
    let names = ESTIMATE_FILES;
    let before: Vec<Vec<u8>> = names
        .iter()
        .map(|n| std::fs::read(out.join(n)).unwrap())
        .collect();
    // The limit lies between the images (written first) and the point cloud of the
    // run that is to fail (the shipped weights, measured in a probe run): three
    // files staged, the fourth fails.
    let probe = tmp.path().join("probe");
    let (ok, _, err) = corrdepth(&["estimate", "--scene", p(&scene), "--out", p(&probe)]);
    assert!(ok, "{err}");
    let sizes: Vec<usize> = names
        .iter()
        .map(|n| std::fs::metadata(probe.join(n)).unwrap().len() as usize)
        .collect();
    let limit_blocks = 200; // sh's `ulimit -f` counts 512-byte blocks: 100 KiB
    assert!(
        sizes[..3].iter().all(|&size| size < limit_blocks * 512),
        "{sizes:?}"
    );
    assert!(sizes[3] > limit_blocks * 512, "{sizes:?}");
    let script = format!(
        "trap '' XFSZ; ulimit -f {limit_blocks}; exec \"$0\" estimate --scene \"$1\" --out \"$2\""
    );
    let run = Command::new("sh")
        .args([
            "-c",
            &script,
            env!("CARGO_BIN_EXE_corrdepth"),
            p(&scene),
            p(&out),
        ])
        .env_remove("CORRDEPTH_ROOT")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("error:") && err.contains("points.ply") && err.contains("disk full?"),
        "{err}"
    );
    for (name, old) in names.iter().zip(&before) {
        assert_eq!(
            &std::fs::read(out.join(name)).unwrap(),
            old,
            "{name} changed"
        );
    }
    let mut left: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(
        left,
        [
            "depth.npy",
            "depth.png",
            "depth_color.png",
            "metrics.json",
            "points.ply"
        ]
    );
}

#[test]
fn train_freeze_keeps_exactly_those_tensors() {
    // One candle step with `--freeze fnet.`: every `fnet.` tensor is bit-identical
    // to the --init weights and every other tensor moved (a nonzero learning rate
    // with weight decay moves every tensor that has a gradient or not, but a tensor
    // dropped from the update must not move at all).
    let tmp = tempfile::tempdir().unwrap();
    let init = random_weights(tmp.path());
    let run = tmp.path().join("run");
    let (ok, _, err) = corrdepth(&[
        "train",
        "--out",
        p(&run),
        "--init",
        p(&init),
        "--steps",
        "3",
        "--warmup",
        "0",
        "--val-every",
        "1",
        "--val-scenes",
        "1",
        "--until",
        "1",
        "--freeze",
        "fnet.",
    ]);
    assert!(ok, "{err}");
    let before = corrdepth_host::weights::Weights::load(&init)
        .unwrap()
        .values();
    let after = corrdepth_host::weights::Weights::load(&run.join("weights.safetensors"))
        .unwrap()
        .values();
    let mut moved = 0;
    for (name, tensor) in &before {
        let b = tensor.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let a = after[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        if name.starts_with("fnet.") {
            assert_eq!(a, b, "{name} is frozen but changed");
        } else if a != b {
            moved += 1;
        }
    }
    let unfrozen = before.keys().filter(|n| !n.starts_with("fnet.")).count();
    assert_eq!(moved, unfrozen, "every tensor outside fnet. should move");
    // A prefix that names nothing is an error, not a silent full fine-tune.
    let (ok, _, err) = corrdepth(&[
        "train",
        "--out",
        p(&tmp.path().join("run2")),
        "--init",
        p(&init),
        "--freeze",
        "fent.",
    ]);
    assert!(!ok && err.contains("--freeze fent."), "{err}");
}
