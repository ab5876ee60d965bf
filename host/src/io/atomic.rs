//! Atomic writes: files and folders appear whole or not at all, and what a killed
//! writer left behind is cleaned up by the next one.

use anyhow::{bail, Context, Result};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, then
/// a rename, so a failure never leaves a half-written file behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_all_atomic(&[(path.to_path_buf(), bytes)])
}

/// Writes several files as one step, all or nothing: every file goes to a
/// temporary name first (`.NAME.tmpPID` beside it); when all are written, each
/// existing target is moved aside (`.NAME.oldPID`) and the new file renamed into
/// place. If any step fails, the files already placed are taken out again and the
/// old ones moved back, so every target keeps its old content (or stays absent),
/// and no temporary file is left. Temporary and set-aside files of the same names
/// that a killed writer left behind (its process gone) are cleaned up first: a
/// set-aside file whose target is missing is moved back, the rest removed.
pub fn write_all_atomic(files: &[(PathBuf, &[u8])]) -> Result<()> {
    let pid = std::process::id();
    let mut staged: Vec<Staged> = Vec::new();
    let result = (|| -> Result<()> {
        for (path, bytes) in files {
            let (dir, name) = split_target(path);
            create_folder(&dir)?;
            clean_orphans(&dir, &name)?;
            let tmp = dir.join(format!(".{name}.tmp{pid}"));
            staged.push(Staged {
                tmp: tmp.clone(),
                aside: dir.join(format!(".{name}.old{pid}")),
                path: path.clone(),
                had_old: false,
                placed: false,
            });
            let mut f = fs::File::create(&tmp)
                .with_context(|| format!("cannot write {}", tmp.display()))?;
            f.write_all(bytes)
                .and_then(|()| f.sync_all())
                .with_context(|| format!("cannot write {} (disk full?)", path.display()))?;
        }
        for st in &mut staged {
            st.place()?;
        }
        Ok(())
    })();
    match &result {
        Ok(()) => {
            for st in &staged {
                let _ = fs::remove_file(&st.aside);
            }
        }
        Err(_) => {
            for st in staged.iter().rev() {
                st.undo();
            }
        }
    }
    result
}

/// One file of [`write_all_atomic`] on its way into place.
struct Staged {
    tmp: PathBuf,
    aside: PathBuf,
    path: PathBuf,
    had_old: bool,
    placed: bool,
}

impl Staged {
    /// Moves the old target aside (if any) and the temporary file into place.
    fn place(&mut self) -> Result<()> {
        if fs::symlink_metadata(&self.path).is_ok_and(|m| m.is_file()) {
            fs::rename(&self.path, &self.aside)
                .with_context(|| format!("cannot replace {}", self.path.display()))?;
            self.had_old = true;
        }
        fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        self.placed = true;
        Ok(())
    }

    /// Undoes [`Staged::place`] as far as it went, and removes the temporary file.
    fn undo(&self) {
        if self.placed {
            let _ = fs::remove_file(&self.path);
        }
        if self.had_old {
            let _ = fs::rename(&self.aside, &self.path);
        }
        let _ = fs::remove_file(&self.tmp);
    }
}

/// Creates an output folder (and its parents), saying so when a file stands in
/// the way (e.g. `--out` naming an existing file).
pub fn create_folder(dir: &Path) -> Result<()> {
    if dir.is_file() {
        bail!(
            "the output folder {} is an existing file: choose another path",
            dir.display()
        );
    }
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

/// A folder written as one unit: everything goes into a fresh staging folder
/// `.NAME.tmpPID` beside the target, and [`StagedDir::commit`] puts it in the
/// target's place (the previous folder set aside as `.NAME.oldPID`, then removed).
/// Until the commit the previous output is untouched; a run killed before it
/// leaves only its staging folder, which the next [`StagedDir::begin`] of the
/// same target removes (and a set-aside folder whose target is missing is moved
/// back), so a folder never mixes two runs.
pub struct StagedDir {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Starts writing `target`: an error when `target` exists and is not a
    /// folder this command wrote before (`marker` in it) and not empty, so that
    /// a wrong `--out` never replaces someone's folder.
    pub fn begin(target: &Path, marker: &str) -> Result<StagedDir> {
        let (dir, name) = split_target(target);
        create_folder(&dir)?;
        clean_orphan_folders(&dir, &name)?;
        if target.exists() {
            let empty = fs::read_dir(target).map(|mut d| d.next().is_none());
            if !target.is_dir() || !(target.join(marker).is_file() || empty.unwrap_or(false)) {
                bail!(
                    "{} exists and is not an earlier output of this command (no {marker}): choose another --out",
                    target.display()
                );
            }
        }
        let staging = dir.join(format!(".{name}.tmp{}", std::process::id()));
        if staging.exists() {
            fs::remove_dir_all(&staging)
                .with_context(|| format!("cannot clear {}", staging.display()))?;
        }
        create_folder(&staging)?;
        Ok(StagedDir {
            target: target.to_path_buf(),
            staging,
            committed: false,
        })
    }

    /// Where to write until the commit.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Puts the staging folder in the target's place (two renames; a kill
    /// between them is repaired by the next `begin`), then removes the old one.
    pub fn commit(mut self) -> Result<()> {
        let (dir, name) = split_target(&self.target);
        let aside = dir.join(format!(".{name}.old{}", std::process::id()));
        let had_old = self.target.exists();
        if had_old {
            fs::rename(&self.target, &aside)
                .with_context(|| format!("cannot set {} aside", self.target.display()))?;
        }
        kill_point("video-between-renames");
        if let Err(e) = fs::rename(&self.staging, &self.target) {
            if had_old {
                let _ = fs::rename(&aside, &self.target);
            }
            return Err(e).with_context(|| format!("cannot write {}", self.target.display()));
        }
        self.committed = true;
        if had_old {
            fs::remove_dir_all(&aside)
                .with_context(|| format!("cannot remove the old {}", aside.display()))?;
        }
        Ok(())
    }
}

impl Drop for StagedDir {
    /// An uncommitted run (an error) removes its staging folder.
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Aborts the process when `CORRDEPTH_KILL_AT` names this point (the kill tests).
pub fn kill_point(name: &str) {
    if std::env::var("CORRDEPTH_KILL_AT").is_ok_and(|v| v == name) {
        std::process::abort();
    }
}

/// The folder (`.` for a bare name) and file name of a target path.
fn split_target(path: &Path) -> (PathBuf, String) {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    (dir.to_path_buf(), name)
}

/// Removes the `.NAME.tmpPID` files of `name` in `dir` whose writer is gone, and
/// puts back a `.NAME.oldPID` whose target is missing (a writer killed between
/// its renames); other set-aside files of dead writers are removed.
fn clean_orphans(dir: &Path, name: &str) -> Result<()> {
    clean_leftovers(dir, name, false)
}

/// [`clean_orphans`] for the staging and set-aside folders of [`StagedDir`].
fn clean_orphan_folders(dir: &Path, name: &str) -> Result<()> {
    clean_leftovers(dir, name, true)
}

/// The leftovers of dead writers of `name` in `dir`: files, or with `folders`
/// folders (see [`clean_orphans`]).
fn clean_leftovers(dir: &Path, name: &str, folders: bool) -> Result<()> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(());
    };
    let target = dir.join(name);
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&format!(".{name}.")) else {
            continue;
        };
        let (kind, pid) = rest.split_at(rest.len().min(3));
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        let path = entry.path();
        if !matches!(kind, "tmp" | "old") || path.is_dir() != folders || !writer_gone(pid, &path) {
            continue;
        }
        if kind == "old" && !target.exists() {
            fs::rename(&path, &target)
        } else if folders {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        }
        .with_context(|| format!("cannot clean up {}", path.display()))?;
    }
    Ok(())
}

/// Whether the process `pid` that wrote `file` is gone: not this process, and no
/// `/proc/PID` (Linux); where there is no `/proc`, when the file is a day old.
pub fn writer_gone(pid: u32, file: &Path) -> bool {
    if pid == std::process::id() {
        return false;
    }
    if Path::new("/proc/self").exists() {
        return !Path::new("/proc").join(pid.to_string()).exists();
    }
    fs::metadata(file)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok())
        .is_some_and(|age| age.as_secs() > 24 * 3600)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rename that fails part-way (the third target is a folder) leaves every
    /// target as it was and no temporary or set-aside file; orphans of a dead
    /// writer are cleaned up by the next write (a set-aside file with its target
    /// missing is put back).
    #[test]
    fn multi_file_writes_are_all_or_nothing_and_orphans_are_cleaned() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let (a, b, c) = (d.join("a.png"), d.join("b.png"), d.join("c.json"));
        fs::write(&a, b"old a").unwrap();
        fs::write(&b, b"old b").unwrap();
        fs::create_dir(&c).unwrap();
        let files = [
            (a.clone(), &b"new a"[..]),
            (b.clone(), &b"new b"[..]),
            (c.clone(), &b"new c"[..]),
        ];
        let err = write_all_atomic(&files).unwrap_err();
        assert!(format!("{err:#}").contains("c.json"), "{err:#}");
        assert_eq!(fs::read(&a).unwrap(), b"old a");
        assert_eq!(fs::read(&b).unwrap(), b"old b");
        let names = |d: &Path| -> Vec<String> {
            let mut v: Vec<String> = fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(d), ["a.png", "b.png", "c.json"]);
        fs::remove_dir(&c).unwrap();
        write_all_atomic(&files).unwrap();
        assert_eq!(fs::read(&c).unwrap(), b"new c");
        // A dead writer's leftovers: a temporary file, a set-aside file whose target
        // is there, and one whose target is missing.
        let dead = u32::MAX - 1;
        fs::write(d.join(format!(".a.png.tmp{dead}")), b"half").unwrap();
        fs::write(d.join(format!(".a.png.old{dead}")), b"older a").unwrap();
        fs::remove_file(d.join("b.png")).unwrap();
        fs::write(d.join(format!(".b.png.old{dead}")), b"old b").unwrap();
        write_atomic(&a, b"newer a").unwrap();
        write_atomic(&d.join("b.txt"), b"x").unwrap();
        // Only the written name's orphans are touched: b.png's set-aside file stays.
        let aside = format!(".b.png.old{dead}");
        assert_eq!(names(d), [aside.as_str(), "a.png", "b.txt", "c.json"]);
        assert_eq!(fs::read(&a).unwrap(), b"newer a");
        clean_orphans(d, "b.png").unwrap();
        assert_eq!(fs::read(&b).unwrap(), b"old b");
        assert_eq!(names(d), ["a.png", "b.png", "b.txt", "c.json"]);
    }
}
