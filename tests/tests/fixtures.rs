//! Everything in fixtures/ is regenerable: re-rendering the bundled scene gives the
//! committed bytes (the command is `./scripts/fixtures`).

use corrdepth_host::scene::write_scene;
use corrdepth_host::synth::{generate, SynthConfig};
use std::path::Path;

#[test]
fn bundled_scenes_are_what_the_generator_renders() {
    for seed in [42u64, 7] {
        check_scene(seed);
    }
}

fn check_scene(seed: u64) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures");
    let cfg = SynthConfig {
        width: 160,
        height: 128,
        sources: 2,
        supersample: 3,
    };
    let tmp = std::env::temp_dir().join(format!("corrdepth-fixture-{}-{seed}", std::process::id()));
    write_scene(&generate(&cfg, seed), &tmp, true).unwrap();
    let name = format!("scene_{seed:06}");
    let committed = root.join("scenes").join(&name);
    for f in [
        "manifest.json",
        "preview.png",
        "frames/000.png",
        "frames/001.png",
        "frames/002.png",
        "frames/000.depth.npy",
        "frames/001.depth.npy",
        "frames/002.depth.npy",
    ] {
        let a = std::fs::read(committed.join(f))
            .unwrap_or_else(|e| panic!("{f}: {e} (run ./scripts/fixtures)"));
        let b = std::fs::read(tmp.join(f)).unwrap();
        assert!(
            a == b,
            "fixtures/scenes/{name}/{f} differs from a fresh render: run ./scripts/fixtures"
        );
    }
    if seed != 42 {
        let _ = std::fs::remove_dir_all(&tmp);
        return;
    }
    let pic = std::fs::read(root.join("pictures/scene_000042.png")).unwrap();
    assert!(
        pic == std::fs::read(tmp.join("preview.png")).unwrap(),
        "fixtures/pictures/scene_000042.png is stale"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

/// The shipped core weights files are exactly what `corrdepth export` makes from
/// the shipped float weights now: f16 directly, q8 after calibrating on the
/// `CALIB_SCENES` synthetic scenes (the core's f32 engine, deterministic). So the
/// q8 golden test and the firmware run what the exporter produces, and a change
/// to the exporter or the calibration shows up here (regenerate with
/// `./scripts/fixtures`).
#[test]
fn shipped_core_files_are_a_fresh_export() {
    use corrdepth_core::Precision;
    use corrdepth_host::export::{
        calibrate, calibration_inputs, export_float, export_q8, CALIB_SCENES, CALIB_SEED,
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights");
    for spec in ["tiny", "small"] {
        let path = root.join(format!("{spec}.safetensors"));
        let w = corrdepth_host::weights::Weights::load(&path).unwrap();
        let f16 = export_float(&w, Precision::F16).unwrap();
        let f32 = export_float(&w, Precision::F32).unwrap();
        let inputs = calibration_inputs(&w.spec, CALIB_SCENES, CALIB_SEED);
        let q8 = export_q8(&w, &calibrate(&f32, &inputs, || {}).unwrap()).unwrap();
        for (precision, fresh) in [("f16", f16), ("q8", q8)] {
            let name = format!("{spec}-{precision}.cdw");
            let committed = std::fs::read(root.join(&name)).unwrap();
            assert!(
                committed == fresh,
                "fixtures/weights/{name} differs from a fresh export ({} vs {} bytes): run ./scripts/fixtures",
                committed.len(),
                fresh.len()
            );
        }
    }
}
