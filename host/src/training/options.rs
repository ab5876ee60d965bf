//! What a training call does: the options of `corrdepth train` (its
//! command line, `corrdepth train --help`, says what each means) and the run
//! string that ties a checkpoint to the options that made it.

use std::path::PathBuf;

/// The options of one training call (see `corrdepth train --help`).
#[derive(Clone)]
pub struct Options {
    /// The run folder.
    pub out: PathBuf,
    /// Total optimiser steps of the run.
    pub steps: u64,
    /// The spec to train.
    pub spec: String,
    /// Seed of the initialisation and the data order.
    pub seed: u64,
    /// Peak AdamW learning rate.
    pub lr: f64,
    /// Linear warm-up steps.
    pub warmup: u64,
    /// Steps between validations and checkpoints.
    pub val_every: u64,
    /// Synthetic validation scenes.
    pub val_scenes: u64,
    /// Continue from the checkpoint in `out`.
    pub resume: bool,
    /// Stop (checkpointing) after this step.
    pub until: Option<u64>,
    /// A logged log.csv to compare this run's losses with.
    pub compare_log: Option<PathBuf>,
    /// Examples per optimiser step.
    pub batch: u64,
    /// What the run trains and validates on.
    pub mix: MixOptions,
}

/// What `corrdepth train` trains and validates on besides synthetic scenes
/// ([`super::data`]).
#[derive(Clone, Default)]
pub struct MixOptions {
    /// Real training scenes.
    pub real: Vec<PathBuf>,
    /// Fraction of examples drawn from `real`.
    pub real_ratio: f64,
    /// Camera effects on the synthetic images.
    pub sensor_effects: bool,
    /// Mirror and scale augmentation.
    pub geometric_augment: bool,
    /// Real validation scenes (they choose best.safetensors).
    pub val_real: Vec<PathBuf>,
    /// Fine-tune from these weights.
    pub init: Option<PathBuf>,
    /// Which implementation trains.
    pub backend: BackendOptions,
    /// Photographs on the synthetic surfaces.
    pub photo_textures: bool,
    /// Folders of photographs for `photo_textures`.
    pub texture_dir: Vec<PathBuf>,
    /// Decay of the weights' moving average (0: none).
    pub ema: f64,
    /// Name prefixes of tensors kept fixed.
    pub freeze: Vec<String>,
    /// Make every example before training starts.
    pub pregenerate: bool,
}

impl MixOptions {
    /// The part of the run string these options add (empty when all are default).
    pub fn run_string(&self) -> String {
        let mut text = String::new();
        if let Some(init) = &self.init {
            text += &format!(" init={}", init.display());
        }
        if !self.real.is_empty() {
            let names: Vec<String> = self
                .real
                .iter()
                .map(|path| path.display().to_string())
                .collect();
            text += &format!(" real={} ratio={}", names.join(","), self.real_ratio);
        }
        if self.sensor_effects {
            text += " sensor_effects";
        }
        if self.geometric_augment {
            text += " geometric_augment";
        }
        if self.photo_textures {
            let dirs: Vec<String> = self
                .texture_dir
                .iter()
                .map(|path| path.display().to_string())
                .collect();
            text += &format!(" photo_textures={}", dirs.join(","));
        }
        if self.ema > 0.0 {
            text += &format!(" ema={}", self.ema);
        }
        if !self.freeze.is_empty() {
            text += &format!(" freeze={}", self.freeze.join(","));
        }
        if self.backend.bf16 {
            // Arithmetic changes the run; the backend alone (f32) does not.
            text += " bf16";
        }
        text
    }

    /// The same options as command-line flags (for the weights' note).
    pub fn flags(&self) -> String {
        let mut text = String::new();
        if let Some(init) = &self.init {
            text += &format!(" --init {}", init.display());
        }
        for real in &self.real {
            text += &format!(" --real {}", real.display());
        }
        if !self.real.is_empty() {
            text += &format!(" --real-ratio {}", self.real_ratio);
        }
        if self.sensor_effects {
            text += " --sensor-effects";
        }
        if self.geometric_augment {
            text += " --geometric-augment";
        }
        if self.photo_textures {
            text += " --photo-textures";
        }
        for dir in &self.texture_dir {
            text += &format!(" --texture-dir {}", dir.display());
        }
        if self.ema > 0.0 {
            text += &format!(" --ema {}", self.ema);
        }
        for prefix in &self.freeze {
            text += &format!(" --freeze {prefix}");
        }
        if self.backend.backend != "candle" {
            text += &format!(" --backend {}", self.backend.backend);
        }
        if self.backend.bf16 {
            text += " --bf16";
        }
        text
    }
}

/// Which implementation trains: `candle` (the reference) or `torch`.
#[derive(Clone)]
pub struct BackendOptions {
    /// Which implementation trains.
    pub backend: String,
    /// Torch device: `cpu` or `cuda`.
    pub device: String,
    /// Torch: bfloat16 convolutions.
    pub bf16: bool,
}

impl Default for BackendOptions {
    fn default() -> Self {
        BackendOptions {
            backend: "candle".into(),
            device: "cpu".into(),
            bf16: false,
        }
    }
}
