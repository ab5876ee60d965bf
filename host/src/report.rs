//! The measured sections of `BENCHMARKS.md`, written by `corrdepth benchmarks`:
//! parsing the example firmware's QEMU output, ELF sizes, and replacing a marked
//! section of a Markdown file (`<!-- begin NAME -->` ... `<!-- end NAME -->`).

use anyhow::{bail, Context, Result};

/// Berkeley `size` of an ELF32 file: `(text, data, bss)` = allocated read-only
/// sections, allocated writable sections with contents, allocated writable
/// sections without (NOBITS).
pub fn elf_sizes(b: &[u8]) -> Result<(u64, u64, u64)> {
    if b.len() < 0x34 || &b[..6] != b"\x7fELF\x01\x01" {
        bail!("not a little-endian ELF32 file");
    }
    let u16_at = |o: usize| -> Result<usize> {
        Ok(u16::from_le_bytes([
            *b.get(o).context("truncated ELF")?,
            *b.get(o + 1).context("truncated ELF")?,
        ]) as usize)
    };
    let u32_at = |o: usize| -> Result<u64> {
        let s = b.get(o..o + 4).context("truncated ELF")?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as u64)
    };
    let (shoff, shentsize, shnum) = (u32_at(0x20)? as usize, u16_at(0x2e)?, u16_at(0x30)?);
    let (mut text, mut data, mut bss) = (0, 0, 0);
    for i in 0..shnum {
        let s = shoff + i * shentsize;
        let (ty, flags, size) = (u32_at(s + 4)?, u32_at(s + 8)?, u32_at(s + 20)?);
        const ALLOC: u64 = 2;
        const WRITE: u64 = 1;
        const NOBITS: u64 = 8;
        if flags & ALLOC == 0 {
            continue;
        }
        if flags & WRITE == 0 {
            text += size;
        } else if ty == NOBITS {
            bss += size;
        } else {
            data += size;
        }
    }
    Ok((text, data, bss))
}

/// What one firmware run printed (see `firmware/src/main.rs`).
#[derive(Clone, Debug, Default)]
pub struct FirmwareRun {
    /// Board line, e.g. `mps2-an386 (Cortex-M4F)`.
    pub board: String,
    /// Depth digest, hex.
    pub digest: String,
    /// AbsRel against the scene's ground truth.
    pub abs_rel: f64,
    /// Instructions per inference.
    pub total: u64,
    /// Instructions per stage, in order.
    pub stages: Vec<(String, u64)>,
    /// Instructions per tap name (layer), in first-seen order, summed over views
    /// and iterations: the work since the previous tap.
    pub layers: Vec<(String, u64)>,
    /// q8 3x3 convolution benchmark: (kernel, instructions, MACs).
    pub conv: Vec<(String, u64, u64)>,
    /// Core weights bytes.
    pub weights: u64,
    /// Arena bytes.
    pub arena: u64,
    /// Painted peak stack bytes.
    pub stack: u64,
    /// The same frame streamed (its sources encoded into the ring beforehand):
    /// depth digest, instructions of the frame alone, instructions to encode one
    /// source frame. `None` when the firmware printed no streaming lines.
    pub stream: Option<StreamRun>,
}

/// The firmware's streamed frame (`Stream::estimate` with cached sources).
#[derive(Clone, Debug, Default)]
pub struct StreamRun {
    /// Depth digest of the streamed frame, hex (equal to the one-shot digest).
    pub digest: String,
    /// Instructions of the streamed frame alone.
    pub frame: u64,
    /// Instructions to encode one source frame into the ring (`Stream::add`).
    pub encode: u64,
}

/// Parses the firmware's semihosting output.
pub fn parse_firmware(out: &str) -> Result<FirmwareRun> {
    let mut r = FirmwareRun::default();
    let num = |s: &str| -> Result<u64> {
        s.split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .with_context(|| format!("no number in `{s}`"))
    };
    for l in out.lines() {
        if let Some(b) = l.strip_prefix("corrdepth firmware on ") {
            r.board = b.trim().to_string();
        } else if let Some(v) = l.strip_prefix("depth digest: ") {
            r.digest = v.trim().to_string();
        } else if let Some(v) = l.strip_prefix("AbsRel vs ground truth: ") {
            r.abs_rel = v.trim().parse().context("bad AbsRel")?;
        } else if let Some(v) = l.strip_prefix("instructions per inference: ") {
            r.total = num(v)?;
        } else if let Some(v) = l.strip_prefix("  layer ") {
            let (name, n) = v.rsplit_once(": ").context("bad layer line")?;
            r.layers.push((name.to_string(), num(n)?));
        } else if let Some(v) = l.strip_prefix("  stage ") {
            let (name, n) = v.rsplit_once(": ").context("bad stage line")?;
            r.stages.push((name.to_string(), num(n)?));
        } else if let Some(v) = l.strip_prefix("conv3x3 q8 ") {
            // `dsp: N instructions for M MACs = X instructions/MAC`
            let (k, rest) = v.split_once(": ").context("bad conv line")?;
            let w: Vec<&str> = rest.split_whitespace().collect();
            let (i, m) = (
                w.first().and_then(|s| s.parse().ok()),
                w.get(3).and_then(|s| s.parse().ok()),
            );
            r.conv.push((
                k.to_string(),
                i.context("bad conv line")?,
                m.context("bad conv line")?,
            ));
        } else if let Some(v) = l.strip_prefix("weights bytes: ") {
            r.weights = num(v)?;
        } else if let Some(v) = l.strip_prefix("arena bytes: ") {
            r.arena = num(v)?;
        } else if let Some(v) = l.strip_prefix("peak stack bytes: ") {
            r.stack = num(v)?;
        } else if let Some(v) = l.strip_prefix("stream digest: ") {
            r.stream.get_or_insert_with(Default::default).digest = v.trim().to_string();
        } else if let Some(v) = l.strip_prefix("instructions per streamed frame: ") {
            r.stream.get_or_insert_with(Default::default).frame = num(v)?;
        } else if let Some(v) = l.strip_prefix("instructions to encode a source frame: ") {
            r.stream.get_or_insert_with(Default::default).encode = num(v)?;
        } else if let Some(v) = l.strip_prefix("error: ") {
            bail!("the firmware failed: {v}");
        }
    }
    if r.total == 0 || r.digest.is_empty() {
        bail!("the firmware output has no inference result:\n{out}");
    }
    Ok(r)
}

/// `1234567` as `1,234,567`.
pub fn thousands(v: u64) -> String {
    let s = v.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The instruction-count section: per stage and board, the implied time, and the
/// q8 3x3 kernel per MAC.
pub fn instructions_markdown(runs: &[FirmwareRun]) -> String {
    let mut s = String::from("| stage |");
    for r in runs {
        s += &format!(" {} |", r.board);
    }
    s += "\n|---|";
    s += &"---:|".repeat(runs.len());
    s += "\n";
    if let Some(first) = runs.first() {
        for (i, (name, _)) in first.stages.iter().enumerate() {
            s += &format!("| {name} |");
            for r in runs {
                let v = r.stages.get(i).map_or(0, |x| x.1);
                s += &format!(" {} |", thousands(v));
            }
            s += "\n";
        }
        s += "| **total** |";
        for r in runs {
            s += &format!(" **{}** |", thousands(r.total));
        }
        s += "\n\n";
        s += "Depth digest and AbsRel against the ground truth: ";
        s += &runs
            .iter()
            .map(|r| format!("{} `{}`, {:.5}", r.board, r.digest, r.abs_rel))
            .collect::<Vec<_>>()
            .join("; ");
        s += ".\n\n";
        s += &stream_markdown(runs);
        if !first.conv.is_empty() {
            s += &conv_markdown(runs);
        }
    }
    s
}

/// The q8 3x3 convolution micro-benchmarks (`conv3x3 q8 KERNEL WxHxCIN->COUT`
/// lines), a row per kernel and layer, a column per board.
fn conv_markdown(runs: &[FirmwareRun]) -> String {
    let mut s = String::from("q8 3x3 convolutions on random data, in the same run:\n\n| kernel | layer (width x height x channels in -> out) | MACs |");
    for r in runs {
        s += &format!(" {} instructions / MAC |", r.board);
    }
    s += "\n|---|---|---:|";
    s += &"---:|".repeat(runs.len());
    s += "\n";
    for (i, (k, _, macs)) in runs[0].conv.iter().enumerate() {
        let (kernel, layer) = k.split_once(' ').unwrap_or((k, ""));
        let label = match kernel {
            "dsp" => "DSP (`LDM` + `SXTB16` + `SMLAD`, `Kernel::Simd`)",
            "dsp-wide" => {
                "DSP, weights widened once (`LDM` + `SMLAD`; `conv_q8_wide_len` more scratch)"
            }
            "scalar" => "portable scalar (`Kernel::Scalar`)",
            other => other,
        };
        s += &format!("| {label} | {layer} | {} |", thousands(*macs));
        for r in runs {
            let v = r
                .conv
                .get(i)
                .map_or(f64::NAN, |c| c.1 as f64 / c.2.max(1) as f64);
            s += &format!(" {v:.3} |");
        }
        s += "\n";
    }
    s
}

/// Streaming on the boards: the frame with its sources' features cached against the
/// one-shot inference (which encodes the sources again). Empty without stream lines.
pub fn stream_markdown(runs: &[FirmwareRun]) -> String {
    if runs.iter().any(|r| r.stream.is_none()) {
        return String::new();
    }
    let mut s = String::from(
        "Streaming (`Stream::estimate`, the two sources' features cached in a ring of two \
         keyframes) against the one-shot inference of the same frame, same run:\n\n| |",
    );
    for r in runs {
        s += &format!(" {} |", r.board);
    }
    s += "\n|---|";
    s += &"---:|".repeat(runs.len());
    s += "\n";
    let row = |label: &str, f: &dyn Fn(&FirmwareRun, &StreamRun) -> String| {
        let mut line = format!("| {label} |");
        for r in runs {
            if let Some(st) = &r.stream {
                line += &format!(" {} |", f(r, st));
            }
        }
        line + "\n"
    };
    s += &row("one-shot inference (encodes all three images)", &|r, _| {
        thousands(r.total)
    });
    s += &row("streamed frame (sources cached)", &|_, st| {
        thousands(st.frame)
    });
    s += &row("streamed / one-shot", &|r, st| {
        format!("{:.3}", st.frame as f64 / r.total.max(1) as f64)
    });
    s += &row("encode one source frame (`Stream::add`)", &|_, st| {
        thousands(st.encode)
    });
    s += &row("streamed depth digest", &|_, st| format!("`{}`", st.digest));
    s + "\n"
}

/// Convolutions the engine runs pixel by pixel inside the lookup (1x1, fused with
/// it: `engine::update`), with the lookup's tap: their work is under that tap.
pub const FUSED_WITH_LOOKUP: [(&str, &str); 2] = [
    ("flow.menc.corr", "flow.corr"),
    ("depth.cenc.conv1", "depth.corr"),
];

/// Multiply-accumulates per tap of `taps` (names in run order) for `spec`: a layer
/// of the spec's table with its own tap counts there; one without (e.g. a GRU's
/// z and r convolutions, a head's last convolution) counts at the next tap after
/// the last tapped layer before it in the table, the tap that closes its work.
pub fn macs_per_tap(spec: &corrdepth_core::spec::Spec, taps: &[String]) -> Vec<u64> {
    let mut macs = vec![0u64; taps.len()];
    let mut last = 0;
    for layer in corrdepth_core::spec::layers(spec).iter() {
        let fused = FUSED_WITH_LOOKUP
            .iter()
            .find(|(conv, _)| *conv == layer.name)
            .and_then(|(_, lookup)| taps.iter().position(|t| t == lookup));
        if let Some(i) = fused {
            macs[i] += layer.macs(spec);
            continue;
        }
        let at = match taps.iter().position(|t| t == layer.name) {
            Some(i) => {
                last = i;
                i
            }
            None => (last + 1).min(taps.len().saturating_sub(1)),
        };
        if let Some(m) = macs.get_mut(at) {
            *m += layer.macs(spec);
        }
    }
    // The level-0 correlation products of every view's pyramid build.
    if let Some(i) = taps.iter().position(|t| t == "corr.pyramid") {
        macs[i] += corrdepth_core::spec::corr_macs(spec);
    }
    macs
}

/// The per-layer profile of one board's run of `tiny`: instructions, MACs and
/// instructions per MAC for every tap, and each one's share of the inference.
pub fn layers_markdown(run: &FirmwareRun) -> String {
    let spec = corrdepth_core::spec::Spec::TINY;
    let names: Vec<String> = run.layers.iter().map(|(n, _)| n.clone()).collect();
    let macs = macs_per_tap(&spec, &names);
    let mut s = format!(
        "Per tap (layer) on {}, same run (instructions since the previous tap, summed over \
         views and iterations; a tap without MACs is elementwise work: residual adds, \
         triangulation, exponentials; `corr.pyramid` is both views' pyramid builds (the \
         correlation products as MACs); `flow.corr` and `depth.corr` are the lookups with \
         the 1x1 convolution fused into them, `report::FUSED_WITH_LOOKUP`):\n\n\
         | tap | instructions | share | MACs | instructions / MAC |\n|---|---:|---:|---:|---:|\n",
        run.board
    );
    for ((name, insns), m) in run.layers.iter().zip(&macs) {
        let per_mac = if *m > 0 {
            format!("{:.2}", *insns as f64 / *m as f64)
        } else {
            "-".into()
        };
        s += &format!(
            "| `{name}` | {} | {:.1} % | {} | {per_mac} |\n",
            thousands(*insns),
            100.0 * *insns as f64 / run.total.max(1) as f64,
            thousands(*m)
        );
    }
    let (insns, m): (u64, u64) = (run.layers.iter().map(|l| l.1).sum(), macs.iter().sum());
    s += &format!(
        "| **all taps** | **{}** | {:.1} % | **{}** | {:.2} |\n",
        thousands(insns),
        100.0 * insns as f64 / run.total.max(1) as f64,
        thousands(m),
        insns as f64 / m.max(1) as f64
    );
    s
}

/// Flash (text + data) and RAM (data + bss + peak stack) of a firmware, bytes.
pub fn flash_and_ram(text: u64, data: u64, bss: u64, stack: u64) -> (u64, u64) {
    (text + data, data + bss + stack)
}

/// README's summary of the firmware: per board, instructions per inference, flash,
/// RAM and the depth digest. `flash_ram[i]` belongs to `runs[i]`.
pub fn summary_markdown(runs: &[FirmwareRun], flash_ram: &[(u64, u64)]) -> String {
    let mut s = String::from("| `tiny` q8 firmware |");
    for r in runs {
        s += &format!(" {} |", r.board);
    }
    s += "\n|---|";
    s += &"---:|".repeat(runs.len());
    s += "\n";
    let mut row = |label: &str, cell: &dyn Fn(usize) -> String| {
        s += &format!("| {label} |");
        for i in 0..runs.len() {
            s += &format!(" {} |", cell(i));
        }
        s += "\n";
    };
    row("instructions per inference (QEMU `-icount`)", &|i| {
        thousands(runs[i].total)
    });
    row("**flash (text + data)**, bytes", &|i| {
        thousands(flash_ram[i].0)
    });
    row("RAM (data + bss + peak stack), bytes", &|i| {
        thousands(flash_ram[i].1)
    });
    row("depth digest", &|i| format!("`{}`", runs[i].digest));
    s
}

/// The size section for one board's ELF and run.
pub fn sizes_markdown(board: &str, text: u64, data: u64, bss: u64, r: &FirmwareRun) -> String {
    let (flash, ram) = flash_and_ram(text, data, bss, r.stack);
    format!(
        "Board {board}:\n\n| | bytes | budget |\n|---|---:|---:|\n\
         | text (code + read-only data: weights, scene, ground truth) | {} | |\n\
         | data | {} | |\n\
         | **flash (text + data)** | **{}** | 1 MiB = 1,048,576 |\n\
         | bss (arena + depth output + statics) | {} | |\n\
         | peak stack (painted and measured) | {} | |\n\
         | **RAM (data + bss + stack)** | **{}** | 768 KiB = 786,432 |\n\
         | core weights file | {} | |\n\
         | arena (`Stream::arena_len(&Spec::TINY, Precision::Q8, 2)` on this target: a ring of two keyframes and the engine's arena) | {} | |\n",
        thousands(text),
        thousands(data),
        thousands(flash),
        thousands(bss),
        thousands(r.stack),
        thousands(ram),
        thousands(r.weights),
        thousands(r.arena),
    )
}

/// Replaces the body between `<!-- begin NAME -->` and `<!-- end NAME -->` in `doc`.
pub fn replace_section(doc: &str, name: &str, body: &str) -> Result<String> {
    let (b, e) = (
        format!("<!-- begin {name} -->"),
        format!("<!-- end {name} -->"),
    );
    let i = doc
        .find(&b)
        .with_context(|| format!("no `{b}` marker in the document"))?;
    let j = doc[i..]
        .find(&e)
        .with_context(|| format!("no `{e}` marker after `{b}`"))?
        + i;
    Ok(format!("{}{b}\n{}{}", &doc[..i], body, &doc[j..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_has_a_row_per_figure_and_a_column_per_board() {
        let run = |board: &str, total: u64| FirmwareRun {
            board: board.into(),
            digest: "a4828d4678628095".into(),
            total,
            ..FirmwareRun::default()
        };
        let runs = [
            run("mps2-an386 (Cortex-M4F)", 634_566_960),
            run("mps2-an500 (Cortex-M7)", 7),
        ];
        let (flash, ram) = flash_and_ram(898_976, 0, 646_544, 12_932);
        assert_eq!((flash, ram), (898_976, 659_476));
        let table = summary_markdown(&runs, &[(flash, ram), (1, 2)]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 6, "{table}");
        assert_eq!(
            lines[0],
            "| `tiny` q8 firmware | mps2-an386 (Cortex-M4F) | mps2-an500 (Cortex-M7) |"
        );
        assert_eq!(
            lines[2],
            "| instructions per inference (QEMU `-icount`) | 634,566,960 | 7 |"
        );
        assert_eq!(lines[3], "| **flash (text + data)**, bytes | 898,976 | 1 |");
        assert_eq!(
            lines[4],
            "| RAM (data + bss + peak stack), bytes | 659,476 | 2 |"
        );
        assert_eq!(
            lines[5],
            "| depth digest | `a4828d4678628095` | `a4828d4678628095` |"
        );
    }

    const OUT: &str = "corrdepth firmware on mps2-an386 (Cortex-M4F)\n\
        conv3x3 q8 dsp 20x16x24->24: 2310800 instructions for 1658880 MACs = 1.393 instructions/MAC\n\
        conv3x3 q8 scalar 20x16x24->24: 19508240 instructions for 1658880 MACs = 11.760 instructions/MAC\n\
        depth digest: ed9841589416886c\n\
        AbsRel vs ground truth: 0.24058\n\
        instructions per inference: 1338445600\n\
        \x20 stage context encoder (cnet): 84773520\n\
        \x20 stage rest (final exp, bookkeeping): 1171960\n\
        \x20 layer fnet.stem: 3000\n\
        \x20 layer flow.gru.convq1: 9000\n\
        weights bytes: 256980\n\
        arena bytes: 522895 (plan 522880)\n\
        peak stack bytes: 45816\n\
        stream digest: ed9841589416886c\n\
        instructions per streamed frame: 1000000000\n\
        instructions to encode a source frame: 169222800\n";

    #[test]
    fn firmware_output_parses() {
        let r = parse_firmware(OUT).unwrap();
        assert_eq!(r.board, "mps2-an386 (Cortex-M4F)");
        assert_eq!(r.digest, "ed9841589416886c");
        assert_eq!(r.total, 1_338_445_600);
        assert_eq!(r.stages.len(), 2);
        assert_eq!(r.layers[1], ("flow.gru.convq1".into(), 9000));
        assert_eq!(r.stages[0], ("context encoder (cnet)".into(), 84_773_520));
        assert_eq!(r.conv[0], ("dsp 20x16x24->24".into(), 2_310_800, 1_658_880));
        assert_eq!((r.weights, r.arena, r.stack), (256_980, 522_895, 45_816));
        let md = instructions_markdown(&[r.clone(), r]);
        assert!(md.contains("| **total** | **1,338,445,600** | **1,338,445,600** |"));
        assert!(md.contains(" 1.393 |"));
        assert!(md.contains("| streamed frame (sources cached) | 1,000,000,000 | 1,000,000,000 |"));
        assert!(md.contains("| streamed / one-shot | 0.747 | 0.747 |"));
        assert!(parse_firmware("error: weights rejected\n").is_err());
        assert!(parse_firmware("nothing").is_err());
    }

    /// Every MAC of the spec is counted at some tap, and a tapped layer's at its
    /// own: over tiny's real tap list the sum equals the spec's total.
    #[test]
    fn macs_per_tap_count_every_layer_once() {
        let spec = corrdepth_core::spec::Spec::TINY;
        let taps: Vec<String> = corrdepth_core::spec::layers(&spec)
            .iter()
            .filter(|l| !l.name.contains(".convz") && !l.name.contains(".convr"))
            .map(|l| l.name.to_string())
            .collect();
        let macs = macs_per_tap(&spec, &taps);
        let total: u64 = corrdepth_core::spec::layers(&spec)
            .iter()
            .map(|l| l.macs(&spec))
            .sum();
        assert_eq!(macs.iter().sum::<u64>(), total);
        let stem = taps.iter().position(|t| t == "fnet.stem").unwrap();
        let layer = corrdepth_core::spec::layer(&spec, "fnet.stem").unwrap();
        assert_eq!(macs[stem], layer.macs(&spec));
        // With the pyramid marker, the correlation products count there.
        let mut marked = taps.clone();
        marked.insert(stem + 1, "corr.pyramid".to_string());
        let macs = macs_per_tap(&spec, &marked);
        let corr = corrdepth_core::spec::corr_macs(&spec);
        assert_eq!(macs[stem + 1], corr);
        assert_eq!(macs.iter().sum::<u64>(), total + corr);
    }

    #[test]
    fn sections_are_replaced_between_markers() {
        let doc = "a\n<!-- begin x -->\nold\n<!-- end x -->\nb\n";
        let new = replace_section(doc, "x", "new\n").unwrap();
        assert_eq!(new, "a\n<!-- begin x -->\nnew\n<!-- end x -->\nb\n");
        assert!(replace_section(doc, "y", "z").is_err());
        assert_eq!(thousands(1234567), "1,234,567");
        assert_eq!(thousands(12), "12");
    }
}
