//! The convolution scratch a spec's plan reserves (`conv_scratch_bytes`): the
//! largest any of its convolutions needs on this target, columns, row bands
//! and the x86-64 strip included. `const fn`s, so the arena size is one.

use crate::arena::bytes_for;
use crate::spec::{GruKind, Spec};
use crate::weights::Precision;

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

/// Longest convolution weight row (`kh * kw * cin`) of `spec`.
const fn max_row(s: &Spec) -> usize {
    let [e0, e1, e2] = [s.enc[0] as usize, s.enc[1] as usize, s.enc[2] as usize];
    let sk = s.stem_k as usize;
    let (hd, cd) = (s.hidden as usize, s.context as usize);
    let (fh, fc) = (s.flow_hidden as usize, s.flow_context as usize);
    let kk = match s.gru {
        GruKind::Conv => 9,
        GruKind::SepConv => 5,
    };
    let [u0, u1, u2] = [s.up[0] as usize, s.up[1] as usize, s.up[2] as usize];
    let cands = [
        sk * sk * 3,
        9 * e0,
        9 * e1,
        9 * e2,
        crate::corr::CHANNELS,
        98,
        9 * (s.motion[0] as usize + s.motion[1] as usize),
        kk * (fh + s.motion[2] as usize + fc),
        9 * fh,
        9 * s.flow_head(),
        9 * s.flow_aux()[0],
        9 * (s.motion[0] as usize + s.flow_aux()[1]),
        9 * s.cenc[0] as usize,
        9 * s.denc[0] as usize,
        kk * (hd + s.cenc[1] as usize + s.denc[1] as usize + cd),
        9 * hd,
        9 * (1 + hd + cd + e1),
        9 * u0,
        9 * (1 + u0 + e0),
        9 * u1,
        9 * (1 + u1 + 3),
        9 * u2,
    ];
    let mut m = 0;
    let mut i = 0;
    while i < cands.len() {
        m = max(m, cands[i]);
        i += 1;
    }
    m
}

/// The q8 scratch (int16) of the convolutions of `spec` whose input has several
/// parts, the largest: their gathered columns ([`crate::nn::conv::Q8_PIXELS`]
/// zero-padded rows) plus their row band ([`crate::nn::conv::conv_q8_band_len`]):
/// the motion encoder's output layer, the GRUs (3x3, or 1x5 and 5x1, bounded by
/// 5x5) and the upsampling fusions (their input channels as in [`max_row`]; those
/// too wide for a band have none). Taken per layer, not as the longest row plus
/// the longest band, which belong to different layers. The band spans a tile of
/// columns, so the width of the map does not enter.
const fn max_multi_part(s: &Spec) -> usize {
    let [e0, e1] = [s.enc[0] as usize, s.enc[1] as usize];
    let (hd, cd) = (s.hidden as usize, s.context as usize);
    let (fh, fc) = (s.flow_hidden as usize, s.flow_context as usize);
    // (the band's bounding k x k kernel, taps of a weight row, input channels)
    let (kk, taps) = match s.gru {
        GruKind::Conv => (3, 9),
        GruKind::SepConv => (5, 5),
    };
    let [u0, u1] = [s.up[0] as usize, s.up[1] as usize];
    let cands = [
        (3, 9, s.motion[0] as usize + s.motion[1] as usize),
        (kk, taps, fh + s.motion[2] as usize + fc),
        (kk, taps, hd + s.cenc[1] as usize + s.denc[1] as usize + cd),
        (3, 9, 1 + hd + cd + e1),
        (3, 9, 1 + u0 + e0),
        (3, 9, 1 + u1 + 3),
    ];
    let mut m = 0;
    let mut i = 0;
    while i < cands.len() {
        let (k, taps, cin) = cands[i];
        let shape = crate::nn::conv::ConvShape {
            h: k,
            w: k,
            cin,
            cout: 1,
            kh: k,
            kw: k,
            stride: 1,
        };
        let cols = crate::nn::conv::Q8_PIXELS * crate::nn::conv::padded(taps * cin);
        m = max(m, cols + crate::nn::conv::conv_q8_band_len(&shape));
        i += 1;
    }
    m
}

/// The x86-64 q8 strip's scratch (int16, [`crate::nn::conv::conv_q8_strip_len`])
/// for the 3x3 layers of `spec` that take it within the tiny q8 arena's 512 KiB:
/// the residual blocks at 1/4 (`enc[1]` channels), the update heads' first
/// layers at 1/8 (the largest: 3,312 int16 for `tiny`, against 2,112 for the
/// columns and bands), the fusion at 1/2 with its skip connection and the second
/// fusion at 1/4. Layers of other widths go through the strip where their
/// strip fits the scratch the rest already need (the full-resolution layers, the
/// encoders at 1/2); the motion encoder's output (5,520) and the correlation
/// encoder's 3x3 (4,416) would take the arena past it, and gather their columns.
/// 0 on other targets.
const fn max_strip(s: &Spec) -> usize {
    let [e0, e1] = [s.enc[0] as usize, s.enc[1] as usize];
    let [u0, u1] = [s.up[0] as usize, s.up[1] as usize];
    let (hd, fh) = (s.hidden as usize, s.flow_hidden as usize);
    let (h, w) = (s.height as usize, s.width as usize);
    // (map height, width, input channels, output channels) of the 3x3 stride-1
    // candidates.
    let cands = [
        (h / 4, w / 4, e1, e1),
        (h / 2, w / 2, 1 + u0 + e0, u1),
        (h / 8, w / 8, hd, hd),
        (h / 8, w / 8, fh, fh),
        (h / 4, w / 4, u0, u0),
    ];
    let mut m = 0;
    let mut i = 0;
    while i < cands.len() {
        let (h, w, cin, cout) = cands[i];
        let shape = crate::nn::conv::ConvShape {
            h,
            w,
            cin,
            cout,
            kh: 3,
            kw: 3,
            stride: 1,
        };
        m = max(m, crate::nn::conv::conv_q8_strip_len(&shape));
        i += 1;
    }
    m
}

/// Bytes of the convolution scratch (the gathered, zero-padded columns of
/// [`crate::nn::conv::Q8_PIXELS`] pixels as int16 and the row band of a
/// multi-part input in q8, or the x86-64 strip's weights and rows (`max_strip`)
/// where that is more; of [`crate::nn::conv::PIXELS`] + 4 pixels as f32 in float
/// builds).
pub const fn conv_scratch_bytes(s: &Spec, precision: Precision) -> usize {
    let row = crate::nn::conv::padded(max_row(s));
    match precision {
        Precision::Q8 => {
            let columns = max(crate::nn::conv::Q8_PIXELS * row, max_multi_part(s));
            bytes_for(max(columns, max_strip(s)), 2)
        }
        _ => bytes_for((crate::nn::conv::PIXELS + 4) * row, 4),
    }
}
