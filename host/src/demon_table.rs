//! The DeMoN table: our methods beside the published ones on DeMoN's four two-view
//! test sets (SUN3D, RGBD, Scenes11, MVS), AbsRel and δ<1.25.
//!
//! Our rows come from one `corrdepth eval --compare` run per set (its
//! `metrics.json`), so every method of a set is measured on the same tuples with one
//! protocol: views fitted as `estimate` fits them, ground truth counted where it is
//! positive and inside the set's depth range (`corrdepth_host::datasets::demon::SETS`).
//! The published rows are copied from Table II ("Evaluation on DeMoN and ETH3D") of
//! *Exploiting Correspondences with All-pairs Correlations for Multi-view Depth
//! Estimation*, which measures at 640x480 under each method's own protocol.

use anyhow::{Context, Result};
use std::path::Path;

/// The four sets, in the paper's column order: (folder name, column title).
pub const SETS: [(&str, &str); 4] = [
    ("sun3d", "SUN3D"),
    ("rgbd", "RGBD"),
    ("scenes11", "Scenes11"),
    ("mvs", "MVS"),
];

/// A published row: method, then (AbsRel, δ<1.25 in %) per set of [`SETS`].
pub type Published = (&'static str, [(f64, f64); 4]);

/// The paper's Table II, the four DeMoN columns (its ETH3D column is another set
/// than ours).
pub const PUBLISHED: [Published; 6] = [
    (
        "COLMAP",
        [
            (0.6232, 32.66),
            (0.5389, 27.49),
            (0.6249, 38.97),
            (0.3841, 48.19),
        ],
    ),
    (
        "DeMoN",
        [
            (0.2137, 73.32),
            (0.1569, 80.11),
            (0.5560, 49.63),
            (0.3105, 64.11),
        ],
    ),
    (
        "DeepMVS",
        [
            (0.2816, 56.22),
            (0.2938, 54.93),
            (0.2100, 68.81),
            (0.2305, 67.37),
        ],
    ),
    (
        "DPSNet",
        [
            (0.1469, 78.12),
            (0.1508, 80.41),
            (0.0500, 96.14),
            (0.0813, 88.53),
        ],
    ),
    (
        "NAS",
        [
            (0.1271, 82.95),
            (0.1314, 85.65),
            (0.0380, 97.54),
            (0.0679, 90.54),
        ],
    ),
    (
        "the paper",
        [
            (0.1068, 87.56),
            (0.0943, 90.95),
            (0.0388, 97.63),
            (0.0656, 90.64),
        ],
    ),
];

/// One of our rows of one set: method name, AbsRel, δ<1.25 (fraction), tuples.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    /// The `eval --compare` row name.
    pub name: String,
    /// Mean AbsRel over the set's tuples.
    pub abs_rel: f64,
    /// Mean fraction of pixels with δ < 1.25.
    pub delta1: f64,
    /// Tuples evaluated.
    pub tuples: usize,
}

/// The rows of an `eval --compare` `metrics.json`, and its network input size
/// (`WxH`, "?" when the file predates the field).
pub fn read_compare(path: &Path) -> Result<(Vec<Measured>, String)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let doc: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let rows = doc["rows"].as_array().with_context(|| {
        format!(
            "{} has no `rows` (not eval --compare output)",
            path.display()
        )
    })?;
    let input = match doc["input"]
        .as_array()
        .map(|v| v.iter().map(|x| x.as_u64()).collect::<Vec<_>>())
    {
        Some(v) if v.len() == 2 && v.iter().all(Option::is_some) => {
            format!("{}x{}", v[0].unwrap_or(0), v[1].unwrap_or(0))
        }
        _ => "?".to_string(),
    };
    let rows = rows
        .iter()
        .map(|r| {
            let number = |key: &str| {
                r["metrics"][key]
                    .as_f64()
                    .with_context(|| format!("{}: a row without metrics.{key}", path.display()))
            };
            Ok(Measured {
                name: r["name"].as_str().unwrap_or("?").to_string(),
                abs_rel: number("abs_rel")?,
                delta1: number("delta1")?,
                tuples: r["tuples"].as_u64().unwrap_or(0) as usize,
            })
        })
        .collect::<Result<_>>()?;
    Ok((rows, input))
}

/// A row's method without its parenthesised detail ("baseline: plane sweep (ZNCC
/// 5x5, 64 planes 0.5-8 m)" -> "baseline: plane sweep"): rows are matched across
/// sets by it, as a baseline's detail (the sweep's range) can differ per set.
fn method(name: &str) -> &str {
    name.split_once(" (").map_or(name, |(method, _)| method)
}

/// The row label: the full name when every set has the same one, else the method
/// with each set's detail ("baseline: plane sweep (SUN3D, RGBD: ...; Scenes11, MVS: ...)").
fn label(names: &[Option<&str>; 4]) -> String {
    let first = names.iter().flatten().next().copied().unwrap_or("?");
    if names.iter().flatten().all(|n| *n == first) {
        return first.to_string();
    }
    let mut groups: Vec<(&str, Vec<&str>)> = Vec::new();
    for (name, (_, title)) in names.iter().zip(SETS) {
        let Some(name) = name else { continue };
        let detail = name
            .split_once(" (")
            .map_or("", |(_, d)| d.trim_end_matches(')'));
        match groups.iter_mut().find(|(d, _)| *d == detail) {
            Some((_, sets)) => sets.push(title),
            None => groups.push((detail, vec![title])),
        }
    }
    let details: Vec<String> = groups
        .iter()
        .map(|(detail, sets)| format!("{}: {detail}", sets.join(", ")))
        .collect();
    format!("{} ({})", method(first), details.join("; "))
}

/// The Markdown table: our rows (the methods of the first set, in its order,
/// matched across sets by `method`; "-" where a set lacks one) and then the
/// published rows, a column pair per set. `ours[i]` holds the rows of
/// [`SETS`]`[i]`; `resolution` names our input size.
pub fn markdown(ours: &[Vec<Measured>; 4], resolution: &str) -> String {
    let mut s = String::from("| method |");
    for (i, (_, title)) in SETS.iter().enumerate() {
        let n = ours[i].first().map_or(0, |r| r.tuples);
        s += &format!(" {title} ({n} pairs) AbsRel | δ<1.25 |");
    }
    s += "\n|---|";
    s += &"---:|---:|".repeat(SETS.len());
    s += "\n";
    for row in &ours[0] {
        let found: Vec<Option<&Measured>> = ours
            .iter()
            .map(|set| set.iter().find(|r| method(&r.name) == method(&row.name)))
            .collect();
        let names = [0, 1, 2, 3].map(|i| found[i].map(|r| r.name.as_str()));
        s += &format!("| {} ({resolution}) |", label(&names));
        for r in &found {
            match r {
                Some(r) => s += &format!(" {:.4} | {:.1} % |", r.abs_rel, 100.0 * r.delta1),
                None => s += " - | - |",
            }
        }
        s += "\n";
    }
    for (name, cells) in PUBLISHED {
        s += &format!("| {name} (published, 640x480) |");
        for (abs_rel, delta1) in cells {
            s += &format!(" {abs_rel:.4} | {delta1:.2} % |");
        }
        s += "\n";
    }
    s
}

/// Reads `dir/<set>/metrics.json` for the four sets and returns the table. The
/// four runs must share one network input size.
pub fn table_from(dir: &Path) -> Result<String> {
    let mut ours: [Vec<Measured>; 4] = Default::default();
    let mut inputs = Vec::new();
    for (i, (set, _)) in SETS.iter().enumerate() {
        let (rows, input) = read_compare(&dir.join(set).join("metrics.json"))?;
        ours[i] = rows;
        inputs.push(input);
    }
    anyhow::ensure!(
        inputs.iter().all(|i| *i == inputs[0]),
        "the four runs under {} have different input sizes ({inputs:?}): run them with one network",
        dir.display()
    );
    Ok(markdown(&ours, &inputs[0]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(name: &str, abs_rel: f64, delta1: f64) -> Measured {
        Measured {
            name: name.to_string(),
            abs_rel,
            delta1,
            tuples: 3,
        }
    }

    #[test]
    fn rows_are_matched_by_name_across_sets() {
        let a = vec![
            row("float reference", 0.2, 0.5),
            row("plane sweep (0.5-8 m)", 0.3, 0.4),
            row("constant (2 m)", 0.5, 0.1),
        ];
        let b = vec![
            row("plane sweep (0.5-8 m)", 0.35, 0.45),
            row("float reference", 0.25, 0.55),
            row("constant (2 m)", 0.6, 0.2),
        ];
        let c = vec![
            row("float reference", 0.1, 0.9),
            row("plane sweep (0.5-32 m)", 0.7, 0.6),
        ];
        let t = markdown(&[a, b, c.clone(), c], "160x128");
        let line = |name: &str| {
            t.lines()
                .find(|l| l.starts_with(&format!("| {name}")))
                .unwrap()
        };
        assert_eq!(
            line("float reference"),
            "| float reference (160x128) | 0.2000 | 50.0 % | 0.2500 | 55.0 % | 0.1000 | 90.0 % | 0.1000 | 90.0 % |"
        );
        assert_eq!(
            line("plane sweep"),
            "| plane sweep (SUN3D, RGBD: 0.5-8 m; Scenes11, MVS: 0.5-32 m) (160x128) | 0.3000 | 40.0 % | 0.3500 | 45.0 % | 0.7000 | 60.0 % | 0.7000 | 60.0 % |"
        );
        assert_eq!(
            line("constant"),
            "| constant (2 m) (160x128) | 0.5000 | 10.0 % | 0.6000 | 20.0 % | - | - | - | - |"
        );
        // The paper's own figures, as its Table II prints them (two decimals in %).
        assert!(line("the paper").contains("| 0.1068 | 87.56 % | 0.0943 | 90.95 % |"));
        assert_eq!(t.lines().count(), 2 + 3 + PUBLISHED.len());
    }

    #[test]
    fn reads_compare_output() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("metrics.json");
        std::fs::write(
            &p,
            r#"{"weights": "w", "input": [160, 128], "rows": [{"name": "core q8", "tuples": 7, "metrics": {"abs_rel": 0.25, "delta1": 0.5}}]}"#,
        )
        .unwrap();
        assert_eq!(
            read_compare(&p).unwrap(),
            (
                vec![Measured {
                    name: "core q8".into(),
                    abs_rel: 0.25,
                    delta1: 0.5,
                    tuples: 7
                }],
                "160x128".to_string()
            )
        );
        std::fs::write(&p, r#"{"rows": [{"name": "x"}]}"#).unwrap();
        assert!(read_compare(&p)
            .unwrap_err()
            .to_string()
            .contains("metrics.abs_rel"));
    }
}
