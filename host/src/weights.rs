//! Float weights: the safetensors file, the spec record in its metadata, and
//! deterministic initialisation.
//!
//! # Tensor names
//! One pair per convolution of [`corrdepth_core::spec::layers`]:
//! `{layer}.weight`, f32, shape `[cout, cin, kh, kw]`; `{layer}.bias`, f32, `[cout]`.
//! The layer names (`fnet.stem`, `cnet.b1.conv1`, `flow.gru.convz1`,
//! `depth.head.conv2`, `up.s3.head2`, ...) are listed by `corrdepth info --layers`.
//!
//! # Metadata
//! One key, `corrdepth`, whose value is a JSON object (one key so that the file's
//! bytes do not depend on hash-map order):
//! `{"format": "1", "spec": {...}, "trained": false, "note": "..."}` with the spec
//! as [`spec_to_json`] writes it, `trained` true for weights that came out of
//! training, and `note` saying how the file was made.
//!
//! # Initialisation
//! Kaiming-uniform `U(-b, b)` with `b = sqrt(6 / fan_in)` from a seeded SplitMix64
//! stream per tensor, zero biases; the last convolution of every residual head
//! (`flow.head.conv2`, `depth.head.conv2`, `up.s*.head2`) is scaled by 0.01 so
//! an untrained network starts near "no change".

use crate::io::write_atomic;
use crate::rng::Rng;
use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor, Var};
use corrdepth_core::spec::{layers, Arch, GruKind, Spec};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Format version in `corrdepth.format`.
pub const FORMAT: &str = "1";

/// The network's float parameters, by tensor name.
pub struct Weights {
    /// The spec they belong to.
    pub spec: Spec,
    /// `{layer}.weight` and `{layer}.bias`, as trainable variables.
    pub vars: BTreeMap<String, Var>,
    /// Whether the weights came out of training.
    pub trained: bool,
    /// Provenance note stored with the file.
    pub note: String,
}

/// The spec as JSON, e.g. `{"width":160,"height":128,"views":2,...}`.
pub fn spec_to_json(s: &Spec) -> String {
    let mut v = serde_json::json!({
        "width": s.width, "height": s.height, "views": s.views, "stem_k": s.stem_k,
        "enc": s.enc, "feat": s.feat, "hidden": s.hidden, "context": s.context,
        "flow_hidden": s.flow_hidden, "flow_context": s.flow_context, "motion": s.motion,
        "cenc": s.cenc, "denc": s.denc, "up": s.up, "flow_iters": s.flow_iters,
        "depth_iters": s.depth_iters, "gru": match s.gru { GruKind::Conv => "conv", GruKind::SepConv => "sepconv" },
    });
    // Written only when not plain, so that the files of plain specs are unchanged.
    if s.arch == Arch::RaftSmall {
        v["arch"] = "raft-small".into();
    }
    v.to_string()
}

/// Parses [`spec_to_json`]'s output and validates it.
pub fn spec_from_json(text: &str) -> Result<Spec> {
    let v: serde_json::Value = serde_json::from_str(text).context("spec metadata is not JSON")?;
    // Every field is range-checked into its type: a value that does not fit is an
    // error, never truncated (`views: 258` must not run as 2 views).
    let int = |k: &str, x: Option<&serde_json::Value>| -> Result<u64> {
        x.and_then(|x| x.as_u64())
            .with_context(|| format!("spec field `{k}` missing or not a non-negative integer"))
    };
    let u16_field = |k: &str| -> Result<u16> {
        let x = int(k, v.get(k))?;
        u16::try_from(x).with_context(|| format!("spec field `{k}` = {x} exceeds {}", u16::MAX))
    };
    let u8_field = |k: &str| -> Result<u8> {
        let x = int(k, v.get(k))?;
        u8::try_from(x).with_context(|| format!("spec field `{k}` = {x} exceeds {}", u8::MAX))
    };
    let widths = |k: &str, len: usize| -> Result<Vec<u16>> {
        let a = v
            .get(k)
            .and_then(|x| x.as_array())
            .with_context(|| format!("spec field `{k}` missing or not an array"))?;
        anyhow::ensure!(
            a.len() == len,
            "spec field `{k}` has {} values, expected {len}",
            a.len()
        );
        a.iter()
            .map(|x| {
                let x = int(k, Some(x))?;
                u16::try_from(x)
                    .with_context(|| format!("spec field `{k}` value {x} exceeds {}", u16::MAX))
            })
            .collect()
    };
    let a2 = |k: &str| -> Result<[u16; 2]> {
        let w = widths(k, 2)?;
        Ok([w[0], w[1]])
    };
    let a3 = |k: &str| -> Result<[u16; 3]> {
        let w = widths(k, 3)?;
        Ok([w[0], w[1], w[2]])
    };
    let gru = match v.get("gru").and_then(|x| x.as_str()) {
        Some("conv") => GruKind::Conv,
        Some("sepconv") => GruKind::SepConv,
        other => bail!("spec field `gru` is {other:?}, expected \"conv\" or \"sepconv\""),
    };
    let arch = match v.get("arch").map(|x| x.as_str()) {
        None => Arch::Plain,
        Some(Some("raft-small")) => Arch::RaftSmall,
        Some(other) => bail!("spec field `arch` is {other:?}, expected \"raft-small\" or absent"),
    };
    let s = Spec {
        width: u16_field("width")?,
        height: u16_field("height")?,
        views: u8_field("views")?,
        stem_k: u8_field("stem_k")?,
        enc: a3("enc")?,
        feat: u16_field("feat")?,
        hidden: u16_field("hidden")?,
        context: u16_field("context")?,
        flow_hidden: u16_field("flow_hidden")?,
        flow_context: u16_field("flow_context")?,
        motion: a3("motion")?,
        cenc: a2("cenc")?,
        denc: a2("denc")?,
        up: a3("up")?,
        flow_iters: u8_field("flow_iters")?,
        depth_iters: u8_field("depth_iters")?,
        gru,
        arch,
    };
    s.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(s)
}

/// Named spec (`tiny`, `small` or `paper`).
pub fn spec_by_name(name: &str) -> Result<Spec> {
    match name {
        "tiny" => Ok(Spec::TINY),
        "small" => Ok(Spec::SMALL),
        "paper" => Ok(Spec::PAPER),
        other => bail!("unknown spec `{other}` (tiny, small or paper)"),
    }
}

fn is_residual_head(name: &str) -> bool {
    name == "flow.head.conv2"
        || name == "depth.head.conv2"
        || (name.starts_with("up.s") && name.ends_with(".head2"))
}

impl Weights {
    /// Deterministic random initialisation (module docs) from `seed`.
    pub fn init(spec: &Spec, seed: u64) -> Result<Weights> {
        spec.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        let dev = Device::Cpu;
        let mut vars = BTreeMap::new();
        for (i, l) in layers(spec).iter().enumerate() {
            let mut rng = Rng::new(seed, 1000 + i as u64);
            let fan_in = (l.cin * l.kh * l.kw) as f64;
            let mut b = (6.0 / fan_in).sqrt();
            if is_residual_head(l.name) {
                b *= 0.01;
            }
            let n = l.cout * l.cin * l.kh * l.kw;
            let w: Vec<f32> = (0..n).map(|_| rng.range(-b, b) as f32).collect();
            let w = Tensor::from_vec(w, (l.cout, l.cin, l.kh, l.kw), &dev)?;
            vars.insert(format!("{}.weight", l.name), Var::from_tensor(&w)?);
            vars.insert(
                format!("{}.bias", l.name),
                Var::from_tensor(&Tensor::zeros(l.cout, DType::F32, &dev)?)?,
            );
        }
        Ok(Weights {
            spec: *spec,
            vars,
            trained: false,
            note: format!("random initialisation, seed {seed}"),
        })
    }

    /// The tensor `name`.
    pub fn get(&self, name: &str) -> Result<&Tensor> {
        self.vars
            .get(name)
            .map(|v| v.as_tensor())
            .with_context(|| format!("weights have no tensor `{name}`"))
    }

    /// Every tensor by name (sharing storage with the variables).
    pub fn values(&self) -> BTreeMap<String, Tensor> {
        self.vars
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect()
    }

    /// An independent copy (new variables with the same values).
    pub fn duplicate(&self) -> Result<Weights> {
        self.with_values(&self.values())
    }

    /// The same spec and note with every tensor taken from `values` (same names
    /// and shapes), as new variables.
    pub fn with_values(&self, values: &BTreeMap<String, Tensor>) -> Result<Weights> {
        let mut vars = BTreeMap::new();
        for (name, var) in &self.vars {
            let t = values
                .get(name)
                .with_context(|| format!("no value for `{name}`"))?;
            anyhow::ensure!(t.dims() == var.dims(), "`{name}` has another shape");
            vars.insert(name.clone(), Var::from_tensor(&t.detach().copy()?)?);
        }
        Ok(Weights {
            spec: self.spec,
            vars,
            trained: self.trained,
            note: self.note.clone(),
        })
    }

    /// All variables, for an optimiser.
    pub fn all_vars(&self) -> Vec<Var> {
        self.vars.values().cloned().collect()
    }

    /// Parameters in total.
    pub fn param_count(&self) -> u64 {
        self.vars.values().map(|v| v.elem_count() as u64).sum()
    }

    /// Serialises to safetensors bytes with the metadata of the module docs.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut data: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, v) in &self.vars {
            let t = v
                .as_tensor()
                .to_dtype(DType::F32)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            let bytes: Vec<u8> = t.iter().flat_map(|x| x.to_le_bytes()).collect();
            data.push((name.clone(), v.dims().to_vec(), bytes));
        }
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = data
            .iter()
            .map(|(n, shape, bytes)| {
                Ok((
                    n.clone(),
                    safetensors::tensor::TensorView::new(
                        safetensors::Dtype::F32,
                        shape.clone(),
                        bytes,
                    )?,
                ))
            })
            .collect::<Result<_, safetensors::SafeTensorError>>()?;
        let spec: serde_json::Value = serde_json::from_str(&spec_to_json(&self.spec))?;
        let record = serde_json::json!({"format": FORMAT, "spec": spec, "trained": self.trained, "note": self.note});
        let mut meta = HashMap::new();
        meta.insert("corrdepth".to_string(), record.to_string());
        Ok(safetensors::serialize(views, Some(meta))?)
    }

    /// Writes the safetensors file atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes()?)
    }

    /// Reads a safetensors file: checks the metadata, that every tensor of the
    /// spec is present with its shape, and that there are no others.
    pub fn load(path: &Path) -> Result<Weights> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("cannot read weights {}", path.display()))?;
        if bytes.starts_with(&corrdepth_core::weights::MAGIC) {
            bail!(
                "{} is a core weights file (.cdw, from `corrdepth export`): pass it as \
                 --core-weights; --weights takes the float .safetensors",
                path.display()
            );
        }
        Self::from_bytes(&bytes).with_context(|| format!("in weights file {}", path.display()))
    }

    /// [`Weights::load`] from bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Weights> {
        let (_, meta) =
            safetensors::SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
        let md = meta.metadata().clone().unwrap_or_default();
        let record: serde_json::Value = serde_json::from_str(
            md.get("corrdepth")
                .context("no `corrdepth` metadata: not a corrdepth weights file")?,
        )
        .context("`corrdepth` metadata is not JSON")?;
        match record.get("format").and_then(|v| v.as_str()) {
            Some(FORMAT) => {}
            Some(v) => bail!("weights format {v}, this build reads {FORMAT}"),
            None => bail!("`corrdepth` metadata has no format"),
        }
        let spec = spec_from_json(
            &record
                .get("spec")
                .context("`corrdepth` metadata has no spec")?
                .to_string(),
        )?;
        let st = safetensors::SafeTensors::deserialize(bytes)?;
        let dev = Device::Cpu;
        let mut vars = BTreeMap::new();
        for l in layers(&spec).iter() {
            for (suffix, shape) in [
                ("weight", vec![l.cout, l.cin, l.kh, l.kw]),
                ("bias", vec![l.cout]),
            ] {
                let name = format!("{}.{suffix}", l.name);
                let t = st
                    .tensor(&name)
                    .with_context(|| format!("tensor `{name}` missing"))?;
                if t.dtype() != safetensors::Dtype::F32 {
                    bail!("tensor `{name}` is {:?}, expected F32", t.dtype());
                }
                if t.shape() != shape.as_slice() {
                    bail!(
                        "tensor `{name}` has shape {:?}, the spec needs {shape:?}",
                        t.shape()
                    );
                }
                let v: Vec<f32> = t
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                if v.iter().any(|x| !x.is_finite()) {
                    bail!("tensor `{name}` holds a non-finite value");
                }
                vars.insert(name, Var::from_tensor(&Tensor::from_vec(v, shape, &dev)?)?);
            }
        }
        if let Some(extra) = st.names().into_iter().find(|n| !vars.contains_key(*n)) {
            bail!("tensor `{extra}` is not part of the spec");
        }
        Ok(Weights {
            spec,
            vars,
            trained: record.get("trained").and_then(|v| v.as_bool()) == Some(true),
            note: record
                .get("note")
                .and_then(|v| v.as_str())
                .unwrap_or_default()
                .to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn spec_fields_out_of_range_are_errors_not_truncated() {
        let tiny = super::spec_to_json(&corrdepth_core::spec::Spec::TINY);
        assert_eq!(
            super::spec_from_json(&tiny).unwrap(),
            corrdepth_core::spec::Spec::TINY
        );
        let mut v: serde_json::Value = serde_json::from_str(&tiny).unwrap();
        for (field, value) in [("views", 258u64), ("width", 70_000), ("flow_iters", 300)] {
            let mut bad = v.clone();
            bad[field] = value.into();
            let e = super::spec_from_json(&bad.to_string())
                .unwrap_err()
                .to_string();
            assert!(e.contains(field) && e.contains("exceeds"), "{field}: {e}");
        }
        v["enc"] = serde_json::json!([12, 20]);
        let e = super::spec_from_json(&v.to_string())
            .unwrap_err()
            .to_string();
        assert!(e.contains("enc"), "{e}");
    }

    use super::*;

    #[test]
    fn round_trip_and_shape_errors_name_the_tensor() {
        let w = Weights::init(&Spec::TINY, 3).unwrap();
        assert_eq!(
            w.param_count(),
            corrdepth_core::spec::param_count(&Spec::TINY)
        );
        let bytes = w.to_bytes().unwrap();
        let back = Weights::from_bytes(&bytes).unwrap();
        assert_eq!(back.spec, Spec::TINY);
        for (n, v) in &w.vars {
            let a = v.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let b = back.vars[n]
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert_eq!(a, b, "{n}");
        }
        // Same seed, same weights; another seed, others.
        let again = Weights::init(&Spec::TINY, 3).unwrap().to_bytes().unwrap();
        assert!(bytes == again, "same seed, different bytes");
        assert!(bytes != Weights::init(&Spec::TINY, 4).unwrap().to_bytes().unwrap());

        // A wrong shape is reported with the tensor's name.
        let mut bad = Weights::init(&Spec::TINY, 3).unwrap();
        bad.vars.insert(
            "fnet.stem.bias".into(),
            Var::from_tensor(&Tensor::zeros(5, DType::F32, &Device::Cpu).unwrap()).unwrap(),
        );
        let err = Weights::from_bytes(&bad.to_bytes().unwrap()).err().unwrap();
        assert!(format!("{err:#}").contains("fnet.stem.bias"), "{err:#}");
        assert!(Weights::from_bytes(b"garbage").is_err());
    }

    #[test]
    fn spec_json_round_trip() {
        for s in [Spec::TINY, Spec::PAPER, Spec::SMALL] {
            assert_eq!(spec_from_json(&spec_to_json(&s)).unwrap(), s);
        }
    }
}
