//! Training checkpoints that survive a kill at any moment.
//!
//! A checkpoint is one file, `checkpoint.bin` in the run folder: the weights and the
//! optimiser state (each the same safetensors bytes as `weights.safetensors` and
//! `optim.safetensors`) in one container, written to a temporary file, flushed, and
//! renamed into place. That rename is the only commit point: a kill before it leaves
//! the previous checkpoint, a kill after it the new one, and never weights of one
//! step beside optimiser state of another. `weights.safetensors` and
//! `optim.safetensors` are written after the commit, for people and for the export
//! commands; `--resume` reads `checkpoint.bin` and uses the two loose files only for
//! a run folder that has no `checkpoint.bin` (runs older than this format, such as
//! the shipped `fixtures/weights/tiny-train`).
//!
//! # Container
//! `CDCKPT01` (8 bytes), then for each of weights and optimiser state its length as
//! a little-endian u64 and its bytes, then the CRC-32 (IEEE, little-endian u32) of
//! everything before it. A torn or foreign file is an error that names the file.
//!
//! # Kill points (tests)
//! With `CORRDEPTH_KILL_AT=<point>` in the environment the process aborts (SIGABRT:
//! no destructors, no flushing, as sudden as `kill -9`) at that point of writing the
//! checkpoint: [`KILL_POINTS`], in order. The recovery test kills a run at each one.

use crate::training::optimiser::AdamW;
use crate::weights::Weights;
use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The checkpoint file in a run folder.
pub const FILE: &str = "checkpoint.bin";
const MAGIC: &[u8; 8] = b"CDCKPT01";

/// Where `CORRDEPTH_KILL_AT` can stop the writer, in the order they are reached.
pub const KILL_POINTS: [&str; 5] = [
    "half-written",
    "written-not-renamed",
    "committed",
    "weights-copied",
    "done",
];

fn kill_point(name: &str) {
    if std::env::var("CORRDEPTH_KILL_AT").is_ok_and(|v| v == name) {
        std::process::abort();
    }
}

fn container(weights: &[u8], optim: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(weights.len() + optim.len() + 28);
    out.extend_from_slice(MAGIC);
    for part in [weights, optim] {
        out.extend_from_slice(&(part.len() as u64).to_le_bytes());
        out.extend_from_slice(part);
    }
    let crc = corrdepth_core::weights::crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Splits a container into (weights bytes, optimiser bytes).
fn parts(bytes: &[u8]) -> Result<(&[u8], &[u8])> {
    if bytes.len() < 28 || &bytes[..8] != MAGIC {
        bail!("not a corrdepth checkpoint (bad magic or too short)");
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if corrdepth_core::weights::crc32(body) != stored {
        bail!("checkpoint checksum mismatch (torn or corrupted file)");
    }
    let mut rest = &body[8..];
    let mut take = || -> Result<&[u8]> {
        let len_bytes: [u8; 8] = rest.get(..8).context("truncated checkpoint")?.try_into()?;
        let len = usize::try_from(u64::from_le_bytes(len_bytes))?;
        let part = rest
            .get(8..8usize.checked_add(len).context("bad length")?)
            .context("truncated checkpoint")?;
        rest = &rest[8 + len..];
        Ok(part)
    };
    let w = take()?;
    let o = take()?;
    Ok((w, o))
}

/// Writes the checkpoint of `w` and `opt` (run string `run`) into `dir`, then the
/// loose `weights.safetensors` and `optim.safetensors` (module docs).
pub fn write(dir: &Path, w: &Weights, opt: &AdamW, run: &str) -> Result<()> {
    let (wb, ob) = (w.to_bytes()?, opt.to_bytes(run)?);
    let bytes = container(&wb, &ob);
    let path = dir.join(FILE);
    let tmp = dir.join(format!(".{FILE}.tmp{}", std::process::id()));
    let result = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        if std::env::var("CORRDEPTH_KILL_AT").is_ok_and(|v| v == KILL_POINTS[0]) {
            f.write_all(&bytes[..bytes.len() / 2])?;
            f.sync_all()?;
            kill_point(KILL_POINTS[0]);
        }
        f.write_all(&bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        f.sync_all()
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        kill_point(KILL_POINTS[1]);
        std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    kill_point(KILL_POINTS[2]);
    crate::io::write_atomic(&dir.join("weights.safetensors"), &wb)?;
    kill_point(KILL_POINTS[3]);
    crate::io::write_atomic(&dir.join("optim.safetensors"), &ob)?;
    kill_point(KILL_POINTS[4]);
    Ok(())
}

/// The run state in `dir`: weights, optimiser state and its run string, from
/// `checkpoint.bin`, or from the loose files of an older run folder without one.
pub fn read(dir: &Path) -> Result<(Weights, AdamW, Option<String>)> {
    let path = dir.join(FILE);
    if path.is_file() {
        let bytes =
            std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let (wb, ob) = parts(&bytes).with_context(|| format!("in {}", path.display()))?;
        let w =
            Weights::from_bytes(wb).with_context(|| format!("weights in {}", path.display()))?;
        let o = AdamW::from_bytes(ob, &w)
            .with_context(|| format!("optimiser state in {}", path.display()))?;
        let run = AdamW::run_of(ob)?;
        return Ok((w, o, run));
    }
    let (wpath, opath) = (
        dir.join("weights.safetensors"),
        dir.join("optim.safetensors"),
    );
    if !wpath.exists() {
        bail!(
            "{} has no checkpoint yet ({FILE}): a run writes its first at step --val-every; \
             start it without --resume",
            dir.display()
        );
    }
    let w = Weights::load(&wpath)?;
    let o = AdamW::load(&opath, &w)?;
    Ok((w, o, AdamW::stored_run(&opath)?))
}

/// The lock file of a run folder, held by the one `train` writing it.
pub const LOCK: &str = ".train.lock";

/// One training process per run folder: `dir/.train.lock` holds the owner's
/// process id while the guard lives (removed on drop). A lock whose process is
/// gone (a killed run, [`crate::io::writer_gone`]) is taken over.
pub struct RunLock {
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock of the existing folder `dir`, or says which process holds it.
    pub fn acquire(dir: &Path) -> Result<RunLock> {
        let path = dir.join(LOCK);
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    write!(f, "{}", std::process::id())
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    return Ok(RunLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    let pid: Option<u32> = text.trim().parse().ok();
                    match pid {
                        Some(pid) if !crate::io::writer_gone(pid, &path) => bail!(
                            "another corrdepth train (process {pid}) is writing {}: wait for it, \
                             or choose another --out",
                            dir.display()
                        ),
                        _ => std::fs::remove_file(&path)
                            .with_context(|| format!("cannot remove stale {}", path.display()))?,
                    }
                }
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot create {}", path.display()))
                }
            }
        }
        bail!("cannot take the lock {}", path.display())
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Removes temporary files that a killed writer left in `dir` (`.NAME.tmpPID`).
pub fn remove_orphans(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(removed);
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.contains(".tmp") {
            std::fs::remove_file(e.path())
                .with_context(|| format!("cannot remove {}", e.path().display()))?;
            removed.push(e.path());
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One holder at a time; released on drop; a dead holder's lock is taken over.
    #[test]
    fn run_lock_excludes_a_second_writer() {
        let dir = tempfile::tempdir().unwrap();
        let lock = RunLock::acquire(dir.path()).unwrap();
        let e = RunLock::acquire(dir.path()).err().unwrap().to_string();
        assert!(e.contains("another corrdepth train"), "{e}");
        drop(lock);
        assert!(!dir.path().join(LOCK).exists());
        // A process id no system hands out (above Linux's largest pid_max).
        std::fs::write(dir.path().join(LOCK), "4294967295").unwrap();
        let taken = RunLock::acquire(dir.path()).unwrap();
        let held = std::fs::read_to_string(dir.path().join(LOCK)).unwrap();
        assert_eq!(held, std::process::id().to_string());
        drop(taken);
    }

    #[test]
    fn containers_round_trip_and_torn_ones_are_errors() {
        let c = container(b"weights", b"optimiser");
        let (w, o) = parts(&c).unwrap();
        assert_eq!((w, o), (&b"weights"[..], &b"optimiser"[..]));
        assert!(parts(&c[..c.len() / 2]).is_err());
        let mut flipped = c.clone();
        flipped[12] ^= 1;
        assert!(parts(&flipped)
            .unwrap_err()
            .to_string()
            .contains("checksum"));
        assert!(parts(b"CDCKPT01 but nothing else here....").is_err());
    }
}
