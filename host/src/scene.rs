//! Writing synthetic scenes to scene folders (layout in [`crate::io`]).

use crate::io::{self, FrameEntry, Manifest, Tuple, MANIFEST_VERSION};
use crate::synth::Scene;
use crate::viz::{depth_picture, depth_range, Picture};
use anyhow::{bail, Context, Result};
use std::fs;
use std::path::Path;

/// The folder name of synthetic scene `seed`.
pub fn scene_dir_name(seed: u64) -> String {
    format!("scene_{seed:06}")
}

/// Writes `scene` into the folder `dir` (created; must not exist unless `force`).
///
/// Everything is written into a temporary sibling folder first and renamed into
/// place at the end, so an interrupted or failed write leaves no partial scene.
/// Besides the manifest and frames it writes `preview.png`: the reference image
/// beside its colour-mapped depth.
pub fn write_scene(scene: &Scene, dir: &Path, force: bool) -> Result<()> {
    if dir.exists() && !force {
        bail!(
            "{} already exists (pass --force to replace it)",
            dir.display()
        );
    }
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scene".into());
    let tmp = parent.join(format!(".{name}.tmp{}", std::process::id()));
    let _ = fs::remove_dir_all(&tmp);
    let result = write_into(scene, &tmp).and_then(|()| {
        // Replace: move the old folder aside, move the new one in, then delete the old,
        // so that a crash at any point leaves one complete scene (or a recoverable aside).
        let aside = parent.join(format!(".{name}.old{}", std::process::id()));
        let had_old = dir.exists();
        if had_old {
            fs::rename(dir, &aside).with_context(|| format!("cannot replace {}", dir.display()))?;
        }
        fs::rename(&tmp, dir)
            .with_context(|| format!("cannot move the scene into {}", dir.display()))?;
        if had_old {
            let _ = fs::remove_dir_all(&aside);
        }
        Ok(())
    });
    if result.is_err() {
        let _ = fs::remove_dir_all(&tmp);
    }
    result
}

fn write_into(scene: &Scene, dir: &Path) -> Result<()> {
    let (w, h) = (scene.width, scene.height);
    fs::create_dir_all(dir.join("frames"))?;
    let mut frames = Vec::new();
    for (i, f) in scene.frames.iter().enumerate() {
        let image = format!("frames/{i:03}.png");
        let depth = format!("frames/{i:03}.depth.npy");
        fs::write(dir.join(&image), io::png_rgb8(w, h, &f.rgb)?)?;
        fs::write(dir.join(&depth), io::npy_f32(h, w, &f.depth))?;
        frames.push(FrameEntry {
            image,
            depth: Some(depth),
            depth_scale: 1.0,
            depth_invalid: None,
            depth_k: None,
            depth_from_disparity: None,
            depth_range: None,
            k: f.k,
            pose: f.pose,
        });
    }
    let manifest = Manifest {
        version: MANIFEST_VERSION,
        width: w,
        height: h,
        seed: Some(scene.seed),
        tuples: vec![Tuple {
            reference: 0,
            sources: (1..frames.len()).collect(),
        }],
        frames,
        skipped: Vec::new(),
    };
    manifest.validate()?;
    fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)? + "\n",
    )?;
    let r = &scene.frames[0];
    let img = Picture {
        width: w,
        height: h,
        rgb: r.rgb.clone(),
    };
    let range = depth_range(&r.depth).unwrap_or((0.0, 1.0));
    let dp = depth_picture(w, h, &r.depth, range);
    let preview = Picture::row(&[&img, &dp], 4);
    fs::write(
        dir.join("preview.png"),
        io::png_rgb8(preview.width, preview.height, &preview.rgb)?,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{generate, SynthConfig};

    /// The same seed gives byte-identical files; an existing folder is refused
    /// without `force` and left as it was; no temporary folder remains.
    #[test]
    fn files_are_byte_identical_for_a_seed() {
        let cfg = SynthConfig {
            width: 48,
            height: 40,
            sources: 2,
            supersample: 2,
        };
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        write_scene(&generate(&cfg, 11), &a, false).unwrap();
        write_scene(&generate(&cfg, 11), &b, false).unwrap();
        for f in [
            "manifest.json",
            "preview.png",
            "frames/000.png",
            "frames/002.depth.npy",
        ] {
            assert!(
                fs::read(a.join(f)).unwrap() == fs::read(b.join(f)).unwrap(),
                "{f} differs"
            );
        }
        // Existing folder without --force: an error, and the folder is untouched.
        assert!(write_scene(&generate(&cfg, 12), &a, false).is_err());
        let (m, _) = crate::io::Manifest::load(&a).unwrap();
        assert_eq!(m.seed, Some(11));
        // Loading back gives the generated depth exactly.
        let v = crate::io::load_view(&m, &a, 1).unwrap();
        assert!(v.depth.unwrap() == generate(&cfg, 11).frames[1].depth);
        assert_eq!(
            fs::read_dir(tmp.path()).unwrap().count(),
            2,
            "no temporary folders left"
        );
    }
}
