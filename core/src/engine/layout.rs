//! The arena plan: where every buffer of one inference lives, as a `const fn` of
//! (spec, precision).
//!
//! The arena is used as two stacks, one growing up from offset 0 ("lo", short-lived
//! buffers of the current stage) and one growing down from the end ("hi",
//! long-lived: the context features, the pyramids). Each stage pushes its buffers
//! and pops them when done, so the plan's size is the largest sum of the two
//! stacks at any point, which is what [`Layout::total`] holds. The engine takes
//! every buffer from this plan (nothing else), and records the highest byte it
//! touched; a test holds that equal to the plan.
//!
//! `tiny` in q8 is the tight case (the 512 KiB budget): the encoders run level by
//! level with the next level's input allocated before the current level's
//! scratch; the 196 lookup values are never stored for the whole map (each
//! pixel's are convolved at once by the 1x1 correlation encoders); the last
//! upsampling stage alternates its buffers between the two stacks.

use crate::arena::bytes_for;
use crate::corr::Shape;
use crate::geometry::MAX_SOURCE_VIEWS;
use crate::spec::{GruKind, Spec};
use crate::weights::Precision;

/// A buffer of the plan: `len` bytes at `off` from the start (lo) or with its
/// start `off` bytes before the end (hi).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reg {
    /// Offset (see above).
    pub off: usize,
    /// Bytes.
    pub len: usize,
    /// From the high end.
    pub hi: bool,
}

impl Reg {
    /// Absolute start for an arena plan of `total` bytes.
    pub const fn start(&self, total: usize) -> usize {
        if self.hi {
            total - self.off
        } else {
            self.off
        }
    }
}

#[derive(Clone, Copy)]
struct Stack {
    lo: usize,
    hi: usize,
    peak: usize,
}

impl Stack {
    const fn bump(&mut self) {
        if self.lo + self.hi > self.peak {
            self.peak = self.lo + self.hi;
        }
    }
    const fn lo(&mut self, len: usize) -> Reg {
        let r = Reg {
            off: self.lo,
            len,
            hi: false,
        };
        self.lo += len;
        self.bump();
        r
    }
    const fn hi(&mut self, len: usize) -> Reg {
        self.hi += len;
        self.bump();
        Reg {
            off: self.hi,
            len,
            hi: true,
        }
    }
}

/// Element sizes of a precision: activations, GRU hidden/gates, pyramid.
pub const fn elem_sizes(p: Precision) -> (usize, usize, usize) {
    match p {
        Precision::F32 => (4, 4, 4),
        Precision::F16 => (2, 2, 2),
        Precision::Q8 => (1, 2, 1),
    }
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

/// Longest convolution weight row (`kh * kw * cin`) of `spec`.
pub const fn max_row(s: &Spec) -> usize {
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

/// The correlation shape of `spec`.
pub const fn corr_shape(s: &Spec) -> Shape {
    Shape {
        h: s.low_h(),
        w: s.low_w(),
        d: s.feat as usize,
    }
}

/// Rows per block of the float pyramid build.
pub const BUILD_ROWS: usize = 16;

/// Every buffer of one inference.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    /// Plan size in bytes (the arena needs this plus up to `ALIGN - 1`).
    pub total: usize,
    /// Convolution scratch (gathered column).
    pub col: Reg,
    // hi, long-lived
    pub(crate) f1: Reg,
    pub(crate) f2: Reg,
    pub(crate) f3: Reg,
    pub(crate) logd: Reg,
    pub(crate) flags: Reg,
    pub(crate) pyr: [Reg; MAX_SOURCE_VIEWS],
    // encoders
    pub(crate) img: Reg,
    pub(crate) fctx: Reg,
    pub(crate) feats: Reg,
    pub(crate) enc: [[Reg; 3]; 3],
    // pyramid build
    pub(crate) build: Reg,
    pub(crate) build_ref: Reg,
    pub(crate) build_src: Reg,
    // flow
    pub(crate) matches: [Reg; MAX_SOURCE_VIEWS],
    pub(crate) flow: Reg,
    pub(crate) fh: Reg,
    pub(crate) fh8: Reg,
    pub(crate) finp: Reg,
    pub(crate) mo: Reg,
    pub(crate) fq: Reg,
    pub(crate) mc: Reg,
    pub(crate) mf: Reg,
    pub(crate) fz: Reg,
    pub(crate) fr: Reg,
    pub(crate) frh: Reg,
    pub(crate) fhd: Reg,
    // depth
    pub(crate) dh: Reg,
    pub(crate) dh8: Reg,
    pub(crate) dctx: Reg,
    pub(crate) coords: [Reg; MAX_SOURCE_VIEWS],
    pub(crate) front: [Reg; MAX_SOURCE_VIEWS],
    pub(crate) dvals: Reg,
    pub(crate) c1: Reg,
    pub(crate) c2: Reg,
    pub(crate) lq: Reg,
    pub(crate) d1: Reg,
    pub(crate) d2: Reg,
    pub(crate) dz: Reg,
    pub(crate) dr: Reg,
    pub(crate) drh: Reg,
    pub(crate) dhd: Reg,
    // upsampling: per stage
    pub(crate) up_feat: [Reg; 2],
    pub(crate) up_logd: [Reg; 2],
    pub(crate) up_luq: [Reg; 3],
    pub(crate) up_fu: [Reg; 3],
    pub(crate) up_a: [Reg; 3],
    pub(crate) up_b: Reg,
    pub(crate) up_hh: [Reg; 3],
    pub(crate) up_img: Reg,
}

const Z: Reg = Reg {
    off: 0,
    len: 0,
    hi: false,
};

/// The plan for `spec` at `precision`.
pub const fn layout(s: &Spec, p: Precision) -> Layout {
    let (e, hs, cs) = elem_sizes(p);
    let q8 = matches!(p, Precision::Q8);
    let (w, h) = (s.width as usize, s.height as usize);
    let p1 = w * h;
    let p2 = (w / 2) * (h / 2);
    let p4 = (w / 4) * (h / 4);
    let n = s.low_w() * s.low_h();
    let [e0, e1, e2] = [s.enc[0] as usize, s.enc[1] as usize, s.enc[2] as usize];
    let d = s.feat as usize;
    let (hd, cd) = (s.hidden as usize, s.context as usize);
    let (fh, fc) = (s.flow_hidden as usize, s.flow_context as usize);
    let [m0, m1, m2] = [
        s.motion[0] as usize,
        s.motion[1] as usize,
        s.motion[2] as usize,
    ];
    let [c0, c1] = [s.cenc[0] as usize, s.cenc[1] as usize];
    let [d0, d1] = [s.denc[0] as usize, s.denc[1] as usize];
    let [u0, u1, u2] = [s.up[0] as usize, s.up[1] as usize, s.up[2] as usize];
    let views = s.views as usize;
    let shape = corr_shape(s);
    let rl = shape.row_len();

    let mut st = Stack {
        lo: 0,
        hi: 0,
        peak: 0,
    };
    let row = crate::nn::conv::padded(max_row(s));
    let col = st.lo(if q8 {
        bytes_for(crate::nn::conv::Q8_PIXELS * row, 2)
    } else {
        bytes_for((crate::nn::conv::PIXELS + 4) * row, 4)
    });
    let lo0 = st.lo;

    // Long-lived (hi): freed in reverse order.
    let f1 = st.hi(bytes_for(p2 * e0, e));
    let hi_f1 = st.hi;
    let f2 = st.hi(bytes_for(p4 * e1, e));
    let f3 = st.hi(bytes_for(n * (hd + cd), e));
    let logd = st.hi(bytes_for(n, 4));
    let flags = st.hi(bytes_for(n, 1));
    let hi_state = st.hi;

    // Encoders.
    let fctx = st.lo(bytes_for(n * (fh + fc), e));
    let lo_fctx = st.lo;
    let feats = st.lo(bytes_for((views + 1) * n * d, e));
    let lo_feats = st.lo;
    let img = st.hi(bytes_for(p1 * 3, e));
    let mut enc = [[Z; 3]; 3];
    let sizes = [p2 * e0, p4 * e1, n * e2];
    // x2 before level 1's scratch; x3 before level 2's rest.
    enc[1][0] = st.lo(bytes_for(sizes[1], e));
    let l1 = st.lo;
    enc[0][0] = st.lo(bytes_for(sizes[0], e));
    enc[0][1] = st.lo(bytes_for(sizes[0], e));
    enc[0][2] = st.lo(bytes_for(sizes[0], e));
    st.lo = l1;
    st.hi = hi_state; // the image is only read by the stem
    enc[2][0] = st.lo(bytes_for(sizes[2], e));
    enc[1][1] = st.lo(bytes_for(sizes[1], e));
    enc[1][2] = st.lo(bytes_for(sizes[1], e));
    enc[2][1] = st.lo(bytes_for(sizes[2], e));
    enc[2][2] = st.lo(bytes_for(sizes[2], e));
    st.lo = lo_feats;

    // Pyramids (hi) and their build scratch (lo).
    let mut pyr = [Z; MAX_SOURCE_VIEWS];
    let mut i = 0;
    while i < views {
        pyr[i] = st.hi(bytes_for(n * rl, cs));
        i += 1;
    }
    let (build, build_ref, build_src) = if q8 {
        (st.lo(bytes_for(rl, 4)), Z, Z)
    } else {
        let b = st.lo(bytes_for(
            crate::corr::build_scratch_len(shape, BUILD_ROWS),
            4,
        ));
        if e == 4 {
            (b, Z, Z)
        } else {
            (b, st.lo(bytes_for(n * d, 4)), st.lo(bytes_for(n * d, 4)))
        }
    };
    st.lo = lo_fctx;

    // Flow initialisation.
    let mut matches = [Z; MAX_SOURCE_VIEWS];
    i = 0;
    while i < views {
        matches[i] = st.lo(bytes_for(2 * n, 4));
        i += 1;
    }
    let lo_view = st.lo;
    let flow = st.lo(bytes_for(2 * n, 4));
    let fhr = st.lo(bytes_for(n * fh, hs));
    let fh8 = st.lo(bytes_for(n * fh, e));
    let finp = st.lo(bytes_for(n * fc, e));
    let mo = st.lo(bytes_for(n * (m2 - 2), e));
    let fq = st.lo(bytes_for(n * 2, e));
    let lo_iter = st.lo;
    let mc = st.lo(bytes_for(n * m0, e));
    let mf = st.lo(bytes_for(n * m1, e));
    st.lo = lo_iter;
    let fz = st.lo(bytes_for(n * fh, hs));
    let fr = st.lo(bytes_for(n * fh, hs));
    let frh = st.lo(bytes_for(n * fh, e));
    st.lo = lo_iter;
    let fhd = st.lo(bytes_for(n * fh, e));
    st.lo = lo_view;
    st.lo = lo0;

    // Depth refinement.
    let dh = st.lo(bytes_for(n * hd, hs));
    let dh8 = st.lo(bytes_for(n * hd, e));
    let dctx = st.lo(bytes_for(n * cd, e));
    let mut coords = [Z; MAX_SOURCE_VIEWS];
    let mut front = [Z; MAX_SOURCE_VIEWS];
    i = 0;
    while i < views {
        coords[i] = st.lo(bytes_for(2 * n, 4));
        front[i] = st.lo(bytes_for(n, 1));
        i += 1;
    }
    let dvals = st.lo(bytes_for(n, 4));
    let lo_d = st.lo;
    let c1r = st.lo(bytes_for(n * c0, e));
    let c2r = st.lo(bytes_for(n * c1, e));
    let lq = st.lo(bytes_for(n, e));
    let d1r = st.lo(bytes_for(n * d0, e));
    let d2r = st.lo(bytes_for(n * d1, e));
    let dz = st.lo(bytes_for(n * hd, hs));
    let dr = st.lo(bytes_for(n * hd, hs));
    let drh = st.lo(bytes_for(n * hd, e));
    st.lo = lo_d;
    let dhd = st.lo(bytes_for(n * hd, e));
    st.lo = lo0;
    st.hi = hi_state; // pyramids die

    // Upsampling. Stage 1 (1/4): outputs first, then scratch.
    let feat1 = st.lo(bytes_for(p4 * u0, e));
    let logd1 = st.lo(bytes_for(p4, 4));
    let lo_s1 = st.lo;
    let luq1 = st.lo(bytes_for(p4, e));
    let fu1 = st.lo(bytes_for(p4 * (hd + cd), e));
    let a1 = st.lo(bytes_for(p4 * u0, e));
    let hh1 = st.lo(bytes_for(p4 * (u0 / 2), e));
    st.lo = lo_s1;
    st.hi = hi_f1; // F2, F3, depth state die
                   // Stage 2 (1/2).
    let feat2 = st.lo(bytes_for(p2 * u1, e));
    let logd2 = st.lo(bytes_for(p2, 4));
    let lo_s2 = st.lo;
    let luq2 = st.lo(bytes_for(p2, e));
    let fu2 = st.lo(bytes_for(p2 * u0, e));
    let a2 = st.lo(bytes_for(p2 * u1, e));
    let hh2 = st.lo(bytes_for(p2 * (u1 / 2), e));
    st.lo = lo_s2;
    st.hi = 0; // F1 dies
               // Stage 3 (1/1): log-depth lives in the caller's output; fu on hi, then
               // fuse1 on lo, fuse2 on hi (fu dead), head1 on lo.
    let fu3 = st.hi(bytes_for(p1 * u1, e));
    st.lo = lo_s1; // feat2 / logd2 are read by fu3 and lu, then die
    let luq3 = st.lo(bytes_for(p1, e));
    let img3 = st.lo(bytes_for(p1 * 3, e));
    let a3 = st.lo(bytes_for(p1 * u2, e));
    st.hi = 0;
    let b3 = st.hi(bytes_for(p1 * u2, e));
    st.lo = lo_s1;
    let hh3 = st.lo(bytes_for(p1 * (u2 / 2), e));

    Layout {
        total: st.peak,
        col,
        f1,
        f2,
        f3,
        logd,
        flags,
        pyr,
        img,
        fctx,
        feats,
        enc,
        build,
        build_ref,
        build_src,
        matches,
        flow,
        fh: fhr,
        fh8,
        finp,
        mo,
        fq,
        mc,
        mf,
        fz,
        fr,
        frh,
        fhd,
        dh,
        dh8,
        dctx,
        coords,
        front,
        dvals,
        c1: c1r,
        c2: c2r,
        lq,
        d1: d1r,
        d2: d2r,
        dz,
        dr,
        drh,
        dhd,
        up_feat: [feat1, feat2],
        up_logd: [logd1, logd2],
        up_luq: [luq1, luq2, luq3],
        up_fu: [fu1, fu2, fu3],
        up_a: [a1, a2, a3],
        up_b: b3,
        up_hh: [hh1, hh2, hh3],
        up_img: img3,
    }
}
