//! A training run killed at each point of writing a checkpoint resumes exactly: the
//! resumed run's losses equal the uninterrupted run's, bit for bit (candle on the CPU
//! is deterministic for a fixed thread count). Kill points: `CORRDEPTH_KILL_AT`
//! (`corrdepth_host::training::checkpoint::KILL_POINTS`), where the process aborts as
//! suddenly as `kill -9`.

use corrdepth_host::training::checkpoint::KILL_POINTS;
use std::path::Path;
use std::process::Command;

fn train(out: &Path, until: u64, resume: bool, kill_at: Option<&str>) -> std::process::ExitStatus {
    let mut c = Command::new(env!("CARGO_BIN_EXE_corrdepth"));
    c.args([
        "train",
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "10",
        "--warmup",
        "2",
    ])
    .args([
        "--val-every",
        "1",
        "--val-scenes",
        "1",
        "--until",
        &until.to_string(),
    ])
    .env("RAYON_NUM_THREADS", "2");
    if resume {
        c.arg("--resume");
    }
    match kill_at {
        Some(k) => c.env("CORRDEPTH_KILL_AT", k),
        None => c.env_remove("CORRDEPTH_KILL_AT"),
    };
    c.output().expect("run corrdepth").status
}

/// `step -> loss, flow, depth` columns of a run's log.csv (the wall time differs).
fn losses(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("log.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(","))
        .collect()
}

#[test]
fn a_kill_at_any_point_of_checkpointing_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    assert!(train(&whole, 3, false, None).success());
    let expected = losses(&whole);
    assert_eq!(expected.len(), 3);
    for point in KILL_POINTS {
        let dir = tmp.path().join(point);
        assert!(train(&dir, 1, false, None).success());
        // Dies while writing the step-2 checkpoint.
        let killed = train(&dir, 2, true, Some(point));
        assert!(!killed.success(), "{point}: the run was not stopped");
        // A kill before the commit point leaves step 1's checkpoint, after it step 2's.
        let bytes = std::fs::read(dir.join("checkpoint.bin")).unwrap();
        assert!(bytes.starts_with(b"CDCKPT01"), "{point}");
        assert!(
            train(&dir, 3, true, None).success(),
            "{point}: resume failed"
        );
        assert_eq!(losses(&dir), expected, "{point}: the resumed run differs");
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp"))
            .collect();
        assert!(
            leftovers.is_empty(),
            "{point}: temporary files left: {leftovers:?}"
        );
    }
}
