//! The q8 path's integer arithmetic against the float formulas it implements:
//! requantization ([`Requant`], the stores of [`QOut`]), the Q0.15 helpers
//! ([`q15_to_i8`], [`mul_q15`]), the sigmoid/tanh tables, the GRU gate arithmetic
//! ([`gru_gates_q8`], [`gru_update_q8`]), the residual output ([`add_relu_q8`]) and
//! the initial hidden state ([`Backend::tanh_init`] of [`Q8`]).
//!
//! Every float formula is evaluated in f64 on the dequantized inputs and compared
//! with the dequantized q8 output. Each bound is derived from the arithmetic
//! before measuring (the derivation is the comment above each test) and is coded
//! as a formula of the steps and scales, never as a fitted constant. Three rules
//! recur:
//! - a rounding `floor(v + 1/2)` to an output step is off by at most 1/2 step;
//! - clamping is 1-Lipschitz, so saturating the float reference the way the code
//!   saturates keeps the bound;
//! - an error `e` on the input of `F` moves the output by at most
//!   `e * sup |F'|` over the interval between the two inputs (mean value theorem).
//!
//! Each bound is also shown not to be vacuous: over the sweep, the q8 output
//! moved by one step up, and by one step down, must each leave the bound
//! somewhere, and where the code rounds a deliberately wrong (truncating) version
//! of the formula must leave it too. The sweeps are exhaustive where the input
//! space allows (every int8 pair, every Q3.12 code) and otherwise a fixed grid
//! plus a fixed-seed random sweep.

use corrdepth_core::engine::backend::{Backend, QParams, Q8};
use corrdepth_core::nn::conv::conv_q8_scratch_len;
use corrdepth_core::nn::ops::{add_relu_q8, gru_gates_q8, gru_update_q8};
use corrdepth_core::nn::quant::{
    mul_q15, q15_to_i8, sigmoid_q, tanh_q, Requant, SIGMOID_TABLE, TABLE_LEN, TANH_TABLE,
};
use corrdepth_core::nn::{conv_q8, ConvShape, Part, QOut};
use corrdepth_core::Kernel;

/// One Q0.15 step is `1 / Q15`.
const Q15: f64 = 32768.0;
/// One Q3.12 step is `1 / Q12`.
const Q12: f64 = 4096.0;
/// Spacing of the sigmoid/tanh table entries in real units (256 Q3.12 codes).
const SEG: f64 = 1.0 / 16.0;
/// Allowance, in output steps, for evaluating a transcendental f64 reference (std's
/// `exp`/`tanh` are within a few ulp, about 1e-16 relative, i.e. below 1e-11 of
/// a Q0.15 step) and the tables' `const fn` exponential (a 20-term Taylor
/// series, of the same order). Not a tolerance on the q8 code.
const ETA: f64 = 1e-9;

fn pow2(k: i32) -> f64 {
    2f64.powi(k)
}

/// SplitMix64, fixed seeds.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `lo..=hi`.
    fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
    /// An i32 of log-uniform magnitude (every bit length equally likely).
    fn i32_any(&mut self) -> i32 {
        let v = self.next();
        (v as i32) >> (v >> 59)
    }
}

/// Errors, bounds and the non-vacuity evidence of one output over one sweep, all
/// in units of the output's step.
struct Tally {
    name: &'static str,
    /// The output step in words and in real units (for the report).
    unit: &'static str,
    step: f64,
    /// Integer output: require that off-by-one outputs leave the bound.
    integer: bool,
    n: u64,
    max_err: f64,
    max_bound: f64,
    min_bound: f64,
    worst_ratio: f64,
    plus_leaves: bool,
    minus_leaves: bool,
    mutant_leaves: Option<bool>,
    fails: u64,
    first: Vec<String>,
}

impl Tally {
    fn new(name: &'static str, unit: &'static str, step: f64) -> Self {
        Tally {
            name,
            unit,
            step,
            integer: true,
            n: 0,
            max_err: 0.0,
            max_bound: 0.0,
            min_bound: f64::INFINITY,
            worst_ratio: 0.0,
            plus_leaves: false,
            minus_leaves: false,
            mutant_leaves: None,
            fails: 0,
            first: Vec::new(),
        }
    }

    fn float(name: &'static str, unit: &'static str) -> Self {
        Tally {
            integer: false,
            ..Tally::new(name, unit, 1.0)
        }
    }

    /// One comparison: q8 output `y`, float reference `r`, derived bound `b`.
    #[inline]
    fn check(&mut self, y: f64, r: f64, b: f64, input: impl FnOnce() -> String) {
        let e = (y - r).abs();
        self.n += 1;
        self.max_err = self.max_err.max(e);
        self.max_bound = self.max_bound.max(b);
        self.min_bound = self.min_bound.min(b);
        if b > 0.0 {
            self.worst_ratio = self.worst_ratio.max(e / b);
        }
        self.plus_leaves |= (y + 1.0 - r).abs() > b;
        self.minus_leaves |= (y - 1.0 - r).abs() > b;
        if e.is_nan() || e > b {
            self.fails += 1;
            if self.first.len() < 10 {
                self.first.push(format!(
                    "  {}: q8 {y}, float {r:.6}, |error| {e:.6} > bound {b:.6} {}",
                    input(),
                    self.unit
                ));
            }
        }
    }

    /// A deliberately wrong version `ym` of the same output (truncation instead of
    /// rounding): it must leave the bound somewhere in the sweep.
    #[inline]
    fn mutant(&mut self, ym: f64, r: f64, b: f64) {
        let out = (ym - r).abs() > b;
        self.mutant_leaves = Some(self.mutant_leaves.unwrap_or(false) | out);
    }

    fn finish(self) {
        println!(
            "{:<34} n {:>9}  max|err| {:>9.5} {} ({:.3e})  bound {:.5}..{:.5} ({:.3e})  \
             max err/bound {:.3}  +1 out {} -1 out {} truncating out {:?}",
            self.name,
            self.n,
            self.max_err,
            self.unit,
            self.max_err * self.step,
            self.min_bound,
            self.max_bound,
            self.max_bound * self.step,
            self.worst_ratio,
            self.plus_leaves,
            self.minus_leaves,
            self.mutant_leaves,
        );
        assert!(
            self.fails == 0,
            "{}: {} of {} outputs outside the derived bound, e.g.\n{}",
            self.name,
            self.fails,
            self.n,
            self.first.join("\n")
        );
        assert!(self.n > 0, "{}: empty sweep", self.name);
        assert!(
            self.max_err > 0.0,
            "{}: the sweep never exercises the rounding",
            self.name
        );
        if self.integer {
            assert!(
                self.plus_leaves && self.minus_leaves,
                "{}: vacuous bound: an output one step off (up: {}, down: {}) never leaves it",
                self.name,
                self.plus_leaves,
                self.minus_leaves
            );
        }
        if let Some(m) = self.mutant_leaves {
            assert!(
                m,
                "{}: the truncating formula stays inside the bound",
                self.name
            );
        }
    }
}

// ---------------------------------------------------------------------------
// Requantization
// ---------------------------------------------------------------------------

/// Bound on `|r.factor() - scale|` for `r = Requant::from_scale(scale)`, scale in
/// `(0, 2^30)`. From the construction: `scale = f 2^e`, `f` in `[0.5, 1)`,
/// `m = round(f 2^31)`, `sh = 31 - e`, so `|m / 2^sh - scale| <= 2^-(sh + 1)` (the
/// `m = 2^31` renormalisation only lowers it). Where `sh` would exceed 62, `m` is
/// halved with `(m + 1) >> 1` (each a rounding of at most 1/2 unit, earlier errors
/// halving) until `sh = 62`: the total stays below one unit, `2^-62`.
fn factor_error(r: &Requant) -> f64 {
    if r.sh < 62 {
        pow2(-(r.sh + 1))
    } else {
        pow2(-62)
    }
}

/// Bound, in output steps, on `|apply(x) - x scale|` (before saturation):
/// `apply` is exactly `floor(x m / 2^sh + 1/2)` (1/2 step from `x factor`), the
/// multiplier is `|x| factor_error` from `x scale`, and the f64 product of the
/// reference rounds by at most `|x scale| 2^-53` (counted twice).
fn requant_bound(r: &Requant, scale: f64, x: f64) -> f64 {
    0.5 + x.abs() * factor_error(r) + (x * scale).abs() * pow2(-52)
}

/// The bound of a clamped output: the unclamped result lies in `[v - e, v + e]`
/// (`v` the exact value), the clamp is monotone, so the output lies in the clamped
/// interval, which also holds the clamped reference: the bound is that interval's
/// largest distance from `clamp(v)` (at most `e`; 0 where the whole interval
/// saturates).
fn clamped_bound(v: f64, e: f64, lo: f64, hi: f64) -> f64 {
    let c = v.clamp(lo, hi);
    ((v + e).clamp(lo, hi) - c).max(c - (v - e).clamp(lo, hi))
}

/// Derivation (`Requant::apply` / `to_i8` / `to_i16` against `x * scale`):
/// `apply(x) = floor(x m / 2^sh + 1/2)` exactly (integer arithmetic; the 32-bit
/// fast branch is proven equal in `quant.rs`), so `|apply(x) - x m / 2^sh| <= 1/2`;
/// `|m / 2^sh - scale| <= factor_error` (see there), so
/// `|apply(x) - x scale| <= 1/2 + |x| factor_error` plus the f64 rounding of the
/// reference: [`requant_bound`] (about `1/2 + |x scale| 2^-31`). `to_i8`/`to_i16`
/// clamp the result; clamping the reference identically keeps the bound
/// ([`clamped_bound`]: 0 where both saturate). The
/// truncating mutant `(x m) >> sh` is up to 1 step off and must leave it.
/// Also exact: for `scale = 2^-k` the reference `x 2^-k` is exact in f64, and the
/// documented tie rule (toward +infinity) gives `floor(x 2^-k + 1/2)` exactly.
#[test]
fn requant_against_the_real_scale() {
    let scales = [
        pow2(-35), // sh would be 66: the halving branch
        3e-12,
        1e-9,
        3.7e-5,
        1.0 / 4096.0,
        0.0123,
        1.0 / 3.0,
        0.5,
        0.999_999,
        1.0,
        7.25,
        1e4,
        3e8,
        pow2(29) * 1.7,
    ];
    let edges = [
        i32::MIN,
        i32::MIN + 1,
        -65536,
        -256,
        -2,
        -1,
        0,
        1,
        2,
        255,
        65536,
        i32::MAX - 1,
        i32::MAX,
    ];
    let mut rng = Rng(0x5eed_0001);
    let mut ta = Tally::new("Requant::apply, |x scale| < 2^40", "step", 1.0);
    let mut ts = Tally::new("Requant::apply, |x scale| <= 2^15", "step", 1.0);
    let mut t8 = Tally::new("Requant::to_i8 (lo -127 and 0)", "int8 step", 1.0);
    let mut t16 = Tally::new("Requant::to_i16", "int16 step", 1.0);
    for &s in &scales {
        let r = Requant::from_scale(s).unwrap();
        assert!(r.is_valid(), "{s}: {r:?}");
        assert!(
            (r.factor() - s).abs() <= factor_error(&r),
            "{s}: multiplier {r:?} off by {} > {}",
            (r.factor() - s).abs(),
            factor_error(&r)
        );
        let xs = edges
            .iter()
            .copied()
            .chain((0..20_000).map(|_| rng.i32_any()));
        for x in xs {
            let xf = x as f64;
            let exact = xf * s;
            let b = requant_bound(&r, s, xf);
            let what = || format!("x {x} scale {s:e} ({r:?})");
            // The i64 result converts to f64 exactly below 2^53.
            if exact.abs() < pow2(40) {
                ta.check(r.apply(x) as f64, exact, b, what);
                let trunc = ((x as i64 * r.m as i64) >> r.sh) as f64;
                ta.mutant(trunc, exact, b);
                if exact.abs() <= 32768.0 {
                    ts.check(r.apply(x) as f64, exact, b, what);
                    ts.mutant(trunc, exact, b);
                }
            }
            for lo in [-127i8, 0] {
                let y = r.to_i8(x, lo) as f64;
                let bc = clamped_bound(exact, b, lo as f64, 127.0);
                t8.check(y, exact.clamp(lo as f64, 127.0), bc, what);
            }
            let bc = clamped_bound(exact, b, -32767.0, 32767.0);
            t16.check(r.to_i16(x) as f64, exact.clamp(-32767.0, 32767.0), bc, what);
        }
    }
    // Ties toward +infinity, exactly, where the reference is exact.
    for k in 1..=12 {
        let s = pow2(-k);
        let r = Requant::from_scale(s).unwrap();
        assert_eq!(r.factor(), s);
        for x in -5000..=5000 {
            let want = (x as f64 * s + 0.5).floor() as i64;
            assert_eq!(r.apply(x), want, "x {x} scale 2^-{k}");
        }
    }
    // Factors >= 2^30 saturate (`m = i32::MAX, sh = 1`): every x != 0 clamps, as
    // the reference does.
    for s in [pow2(30), pow2(31), 1e12] {
        let r = Requant::from_scale(s).unwrap();
        for x in edges {
            let exact = x as f64 * s;
            assert_eq!(r.to_i8(x, -127) as f64, exact.clamp(-127.0, 127.0));
            assert_eq!(r.to_i8(x, 0) as f64, exact.clamp(0.0, 127.0));
            assert_eq!(r.to_i16(x) as f64, exact.clamp(-32767.0, 32767.0));
        }
    }
    ta.finish();
    ts.finish();
    t8.finish();
    t16.finish();
}

/// Derivation (the stores of `conv_q8`, [`QOut`]): a 1x1 convolution of one
/// channel has the exact accumulator `acc = bias + w x`. `QOut::I8` stores
/// `to_i8(acc)` (`lo` = 0 with ReLU, else -127) and `QOut::I16` `to_i16(acc)`: the
/// float formula is `clamp(acc * scale, lo, hi)` and the bound is
/// [`requant_bound`]`(acc)` through [`clamped_bound`], as for [`Requant`].
/// `QOut::F32` stores
/// `acc as f32 * scale`: `acc` is exact in f32 (`|acc| < 2^24`) and the product
/// rounds once, `|error| <= |acc scale| 2^-24` (plus, with `add`, one more
/// rounding of the sum, `|sum| 2^-24`). Every int8 input (256 pixels), both
/// kernels; the channels' scales make `I8` and `I16` saturate.
#[test]
fn conv_output_stores_against_float() {
    let x: Vec<i8> = (-128..=127).map(|v| v as i8).collect();
    let w: [i8; 5] = [127, -93, 1, -127, 127];
    let bias: [i32; 5] = [0, 1000, -5, 2_000_000, 0];
    let scales: [f64; 5] = [1.0 / 128.0, 0.013, 3.7, 1.0 / 20000.0, 2.5];
    let rq: Vec<Requant> = scales
        .iter()
        .map(|&s| Requant::from_scale(s).unwrap())
        .collect();
    let sc32: Vec<f32> = scales.iter().map(|&s| s as f32).collect();
    let s = ConvShape {
        h: 16,
        w: 16,
        cin: 1,
        cout: 5,
        kh: 1,
        kw: 1,
        stride: 1,
    };
    let parts = [Part { data: &x[..], c: 1 }];
    let n = 256 * 5;
    let mut scratch = vec![0i16; conv_q8_scratch_len(&s)];
    let mut t8 = Tally::new("QOut::I8 (relu and not)", "int8 step", 1.0);
    let mut t16 = Tally::new("QOut::I16", "int16 step", 1.0);
    let mut tf = Tally::float("QOut::F32 (add and not)", "(real)");
    let acc = |p: usize, co: usize| bias[co] as i64 + w[co] as i64 * x[p] as i64;
    for k in [Kernel::Scalar, Kernel::Simd] {
        for relu in [false, true] {
            let mut out = vec![0i8; n];
            let o = QOut::I8 {
                out: &mut out,
                relu,
            };
            conv_q8(k, &s, &parts, &w, &bias, &rq, o, &mut scratch).unwrap();
            let lo = if relu { 0.0 } else { -127.0 };
            for p in 0..256 {
                for co in 0..5 {
                    let a = acc(p, co) as f64;
                    let e = requant_bound(&rq[co], scales[co], a);
                    let b = clamped_bound(a * scales[co], e, lo, 127.0);
                    let r = (a * scales[co]).clamp(lo, 127.0);
                    let what = || format!("{k:?} relu {relu} x {} channel {co}", x[p]);
                    t8.check(out[p * 5 + co] as f64, r, b, what);
                }
            }
        }
        let mut out = vec![0i16; n];
        let o = QOut::I16 { out: &mut out };
        conv_q8(k, &s, &parts, &w, &bias, &rq, o, &mut scratch).unwrap();
        for p in 0..256 {
            for co in 0..5 {
                let a = acc(p, co) as f64;
                let e = requant_bound(&rq[co], scales[co], a);
                let b = clamped_bound(a * scales[co], e, -32767.0, 32767.0);
                let r = (a * scales[co]).clamp(-32767.0, 32767.0);
                let what = || format!("{k:?} x {} channel {co}", x[p]);
                t16.check(out[p * 5 + co] as f64, r, b, what);
            }
        }
        for (add, start) in [(false, 0.0f32), (true, 0.75f32)] {
            let mut out = vec![start; n];
            let o = QOut::F32 {
                out: &mut out,
                scale: &sc32,
                add,
            };
            conv_q8(k, &s, &parts, &w, &bias, &[], o, &mut scratch).unwrap();
            for p in 0..256 {
                for co in 0..5 {
                    let a = acc(p, co) as f64;
                    assert!(a.abs() < pow2(24));
                    let prod = a * sc32[co] as f64;
                    let r = if add { start as f64 + prod } else { prod };
                    let b = prod.abs() * pow2(-24) + if add { r.abs() * pow2(-24) } else { 0.0 };
                    let what = || format!("{k:?} add {add} x {} channel {co}", x[p]);
                    tf.check(out[p * 5 + co] as f64, r, b, what);
                }
            }
        }
    }
    t8.finish();
    t16.finish();
    tf.finish();
}

/// Derivation (`q15_to_i8`, `mul_q15`, the Q0.15 requantizations of the GRU):
/// `q15_to_i8(h) = clamp((h + 128) >> 8, -127, 127)` is `floor(h / 256 + 1/2)`,
/// within 1/2 int8 step of the real `h / 32768` in steps of `1/128`, i.e. of
/// `h / 256`, then clamped (the reference clamps identically). `mul_q15(a, b) =
/// floor(a b / 2^15 + 1/2)` is within 1/2 Q0.15 step of `a b / 32768` (exact in
/// f64). Both bounds are exactly 1/2; the truncating mutants (`h >> 8`,
/// `(a b) >> 15`) are up to one step off. Exhaustive for `q15_to_i8`; for
/// `mul_q15` every gate value `a` in `[0, 32767]` against a grid of `b` over the
/// range `gru_update_q8` passes (`tanh(q) - h`, `[-65534, 65534]`).
#[test]
fn q15_requantization_against_float() {
    let mut t8 = Tally::new("q15_to_i8", "int8 step", 1.0 / 128.0);
    for h in i16::MIN..=i16::MAX {
        let r = (h as f64 / 256.0).clamp(-127.0, 127.0);
        let what = || format!("h {h}");
        t8.check(q15_to_i8(h) as f64, r, 0.5, what);
        t8.mutant(((h as i32) >> 8).clamp(-127, 127) as f64, r, 0.5);
    }
    let mut tm = Tally::new("mul_q15", "Q0.15 step", 1.0 / Q15);
    let mut bs: Vec<i32> = (-65534..=65534).step_by(4099).collect();
    bs.extend([-65534, -32768, -32767, -1, 0, 1, 2, 3, 32767, 65534]);
    for a in 0..=32767 {
        for &b in &bs {
            let r = a as f64 * b as f64 / Q15;
            let what = || format!("a {a} b {b}");
            tm.check(mul_q15(a, b) as f64, r, 0.5, what);
            tm.mutant(((a * b) >> 15) as f64, r, 0.5);
        }
    }
    t8.finish();
    tm.finish();
}

// ---------------------------------------------------------------------------
// The sigmoid / tanh tables
// ---------------------------------------------------------------------------

#[derive(Clone, Copy, Debug)]
enum Fun {
    Sigmoid,
    Tanh,
}

impl Fun {
    fn f(self, x: f64) -> f64 {
        match self {
            Fun::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Fun::Tanh => x.tanh(),
        }
    }
    /// `|F''(x)|`: sigmoid'' = s (1 - s) (1 - 2 s), tanh'' = -2 t (1 - t^2).
    fn d2(self, x: f64) -> f64 {
        let v = self.f(x);
        match self {
            Fun::Sigmoid => (v * (1.0 - v) * (1.0 - 2.0 * v)).abs(),
            Fun::Tanh => (2.0 * v * (1.0 - v * v)).abs(),
        }
    }
    /// Where `|F''|` peaks on `x > 0` (`F''' = 0`): sigmoid at `ln(2 + sqrt 3)`
    /// (`s = (3 + sqrt 3) / 6`), tanh at half that (`t = 1 / sqrt 3`). `|F''|` is
    /// 0 at 0, rises to the peak and falls after it (and is even).
    fn peak(self) -> f64 {
        let c = (2.0 + 3f64.sqrt()).ln();
        match self {
            Fun::Sigmoid => c,
            Fun::Tanh => 0.5 * c,
        }
    }
    fn table(self) -> &'static [i16; TABLE_LEN] {
        match self {
            Fun::Sigmoid => &SIGMOID_TABLE,
            Fun::Tanh => &TANH_TABLE,
        }
    }
    fn q(self, x: i16) -> i16 {
        match self {
            Fun::Sigmoid => sigmoid_q(x),
            Fun::Tanh => tanh_q(x),
        }
    }
}

/// Derived bound on table entry `i` (Q0.15 steps): the entry is `F(-8 + i/16)`
/// rounded to nearest (1/2 step) and clamped to `[-32767, 32767]`, which where
/// `|32768 F| > 32767.5` costs `|32768 F| - 32767` (< 1) instead.
fn entry_bound(fun: Fun, i: usize) -> f64 {
    let v = Q15 * fun.f(-8.0 + i as f64 * SEG).abs();
    0.5f64.max(v - 32767.0) + ETA
}

/// The derived bound of `fun.q(x)` against `32768 F(x / 4096)` for every Q3.12
/// code `x` (index `x + 32768`), in Q0.15 steps.
///
/// `interp` computes `y = t[i] + floor(d f / 256 + 1/2)` with `d = t[i+1] - t[i]`,
/// `u = x + 32768`, `i = u >> 8`, `f = u & 255`; with `theta = f / 256` the real
/// input is exactly `a + theta h` (`a = -8 + i/16`, `h = 1/16`). So
/// `y = (1 - theta) t[i] + theta t[i+1] + rho`, `|rho| <= 1/2`, and
/// `|y - 32768 F(x)| <= 1/2 + (1 - theta) e_i + theta e_(i+1)
///                      + 32768 theta (1 - theta) h^2 / 2 * M2_i`,
/// the last term the error of linear interpolation of exact values
/// (`(x - a)(b - x) / 2 * max |F''|`), `M2_i = max |F''|` over the segment: the
/// larger end value, or the peak where it lies inside. Worst cases: sigmoid
/// `1/2 + 1/2 + 16 / (6 sqrt 3) = 2.54` steps (7.8e-5), tanh
/// `1/2 + 1/2 + 16 * 4 / (3 sqrt 3) = 13.3` steps (4.1e-4).
fn table_bounds(fun: Fun) -> Vec<f64> {
    let e: Vec<f64> = (0..TABLE_LEN).map(|i| entry_bound(fun, i)).collect();
    let m2: Vec<f64> = (0..TABLE_LEN - 1)
        .map(|i| {
            let a = -8.0 + i as f64 * SEG;
            let b = a + SEG;
            let mut m = fun.d2(a).max(fun.d2(b));
            for c in [-fun.peak(), fun.peak()] {
                if a <= c && c <= b {
                    m = m.max(fun.d2(c));
                }
            }
            m
        })
        .collect();
    (0..65536usize)
        .map(|u| {
            let (i, th) = (u >> 8, (u & 255) as f64 / 256.0);
            0.5 + (1.0 - th) * e[i]
                + th * e[i + 1]
                + Q15 * th * (1.0 - th) * SEG * SEG / 2.0 * m2[i]
                + ETA
        })
        .collect()
}

/// The float reference `32768 F(x / 4096)` for every Q3.12 code (index `x + 32768`).
fn table_refs(fun: Fun) -> Vec<f64> {
    (0..65536)
        .map(|u| Q15 * fun.f((u as f64 - 32768.0) / Q12))
        .collect()
}

/// `interp` with truncation instead of rounding: the wrong formula that the bound
/// must catch.
fn interp_truncating(fun: Fun, x: i16) -> f64 {
    let t = fun.table();
    let u = x as i32 + 32768;
    let (i, f) = ((u >> 8) as usize, u & 255);
    let (a, b) = (t[i] as i32, t[i + 1] as i32);
    (a + (((b - a) * f) >> 8)) as f64
}

/// Derivation: see [`entry_bound`] and [`table_bounds`]. The entries are checked
/// against their bound first (the bound's premise), then `sigmoid_q` and `tanh_q`
/// over every Q3.12 code, -32768 (-8) and 32767 (8 - 1/4096) included.
#[test]
fn sigmoid_and_tanh_tables_against_float() {
    for fun in [Fun::Sigmoid, Fun::Tanh] {
        let t = fun.table();
        for (i, &ti) in t.iter().enumerate() {
            let x = -8.0 + i as f64 * SEG;
            let e = (ti as f64 - Q15 * fun.f(x)).abs();
            assert!(
                e <= entry_bound(fun, i),
                "{fun:?} table entry {i} (x {x}): {ti} off {e} > {}",
                entry_bound(fun, i)
            );
        }
        let name = match fun {
            Fun::Sigmoid => "sigmoid_q",
            Fun::Tanh => "tanh_q",
        };
        let mut tally = Tally::new(name, "Q0.15 step", 1.0 / Q15);
        let (bound, refs) = (table_bounds(fun), table_refs(fun));
        for x in i16::MIN..=i16::MAX {
            let u = (x as i32 + 32768) as usize;
            let what = || format!("x {x} ({})", x as f64 / Q12);
            tally.check(fun.q(x) as f64, refs[u], bound[u], what);
            tally.mutant(interp_truncating(fun, x), refs[u], bound[u]);
        }
        tally.finish();
    }
}

// ---------------------------------------------------------------------------
// The GRU
// ---------------------------------------------------------------------------

/// Derivation (`gru_gates_q8` against `z = sigmoid(a_z)`, `r = sigmoid(a_r)`,
/// `rh = r h`, with `a = code / 4096`, `h = code / 32768`):
/// - `z`, `r`: `sigmoid_q` of the Q3.12 code, bound [`table_bounds`] (at most
///   2.54 Q0.15 steps); every code.
/// - `rh8 = q15_to_i8(p)`, `p = mul_q15(r', h)`, `r' = sigmoid_q(a_r)`:
///   `|p - r' h / 32768| <= 1/2` and `|r' - 32768 sigmoid(a_r)| <= B(a_r)`, so
///   `|p - 32768 r h| <= 1/2 + |h| / 32768 * B(a_r)` Q0.15 steps; `q15_to_i8`
///   rounds to a 1/128 step (1/2) and the reference `128 r h` is clamped to
///   `[-127, 127]` alike: `|rh8 - 128 r h| <= 1/2 + (1/2 + |h| B(a_r) / 32768) / 256`
///   int8 steps (at most 0.512). Every `a_r` code against a grid of `h`
///   (both ends, 0, +-1 included). Mutant: `q15_to_i8` truncating (`p >> 8`).
#[test]
fn gru_gates_q8_against_float() {
    let (bound, refs) = (table_bounds(Fun::Sigmoid), table_refs(Fun::Sigmoid));
    let mut tz = Tally::new("gru_gates_q8 z, r", "Q0.15 step", 1.0 / Q15);
    let mut trh = Tally::new("gru_gates_q8 rh8", "int8 step", 1.0 / 128.0);
    let codes: Vec<i16> = (i16::MIN..=i16::MAX).collect();
    let mut hs: Vec<i16> = (-32768..=32767).step_by(4099).map(|v| v as i16).collect();
    hs.extend([
        -32767, -256, -129, -128, -1, 0, 1, 127, 128, 255, 32766, 32767,
    ]);
    let n = codes.len();
    let (mut z, mut r, mut rh8) = (vec![0i16; n], vec![0i16; n], vec![0i8; n]);
    for &hv in &hs {
        let h = vec![hv; n];
        z.copy_from_slice(&codes);
        r.copy_from_slice(&codes);
        r.reverse();
        gru_gates_q8(&h, &mut z, &mut r, &mut rh8).unwrap();
        for i in 0..n {
            let (az, ar) = (codes[i], codes[n - 1 - i]);
            let (uz, ur) = ((az as i32 + 32768) as usize, (ar as i32 + 32768) as usize);
            if hv == hs[0] {
                // The gates do not depend on h: check them once.
                tz.check(z[i] as f64, refs[uz], bound[uz], || format!("a_z {az}"));
                tz.check(r[i] as f64, refs[ur], bound[ur], || format!("a_r {ar}"));
            }
            let sig = refs[ur] / Q15;
            let reference = (128.0 * sig * hv as f64 / Q15).clamp(-127.0, 127.0);
            let b = 0.5 + (0.5 + (hv as f64).abs() / Q15 * bound[ur]) / 256.0;
            let what = || format!("a_r {ar} h {hv}");
            trh.check(rh8[i] as f64, reference, b, what);
            let p = mul_q15(r[i] as i32, hv as i32);
            trh.mutant((p >> 8).clamp(-127, 127) as f64, reference, b);
        }
    }
    tz.finish();
    trh.finish();
}

/// Derivation (`gru_update_q8` against `h' = h + z (tanh(a_q) - h)`, i.e.
/// `(1 - z) h + z tanh(a_q)`, with `h, z = code / 32768`, `a_q = code / 4096`):
/// with `T = tanh_q(a_q)`, `|T - 32768 tanh(a_q)| <= Bt(a_q)` ([`table_bounds`]);
/// the code computes `h + floor(z (T - h) / 2^15 + 1/2)`, within 1/2 Q0.15 step of
/// `h + z (T - h) / 32768`, which is `z / 32768 * |T - 32768 tanh|` from the
/// scaled reference; both are clamped to `[-32767, 32767]`:
/// `|h' - 32768 h'_ref| <= 1/2 + z / 32768 * Bt(a_q)` Q0.15 steps (1/2 at z = 0,
/// at most 13.8 near `|a_q| = 0.66` with z near 1). `h8 = q15_to_i8(h')`:
/// `1/2 + that / 256` int8 steps against `clamp(128 h'_ref, -127, 127)`.
/// A grid of gates (0, 1, 1/2 +- 1 step, 1 - 1 step ...) and states (both ends,
/// -32768 included, 0, +-1) against every `a_q` code (gate codes 1, 32766, 32767
/// with state codes -32768, 0, 32767) or every 7th code, then a fixed-seed random
/// sweep of 65536 triples. Mutants: the gate product truncating
/// (`(z (T - h)) >> 15`), and `q15_to_i8` truncating.
#[test]
fn gru_update_q8_against_float() {
    let (bound, refs) = (table_bounds(Fun::Tanh), table_refs(Fun::Tanh));
    let mut th = Tally::new("gru_update_q8 h", "Q0.15 step", 1.0 / Q15);
    let mut t8 = Tally::new("gru_update_q8 h8", "int8 step", 1.0 / 128.0);
    let mut one = |hv: i16, zv: i16, aq: i16, out: i16, out8: i8| {
        let u = (aq as i32 + 32768) as usize;
        let zr = zv as f64 / Q15;
        let reference = (hv as f64 + zr * (refs[u] - hv as f64)).clamp(-32767.0, 32767.0);
        let b = 0.5 + zr * bound[u];
        let what = || format!("h {hv} z {zv} a_q {aq}");
        th.check(out as f64, reference, b, what);
        let t = tanh_q(aq) as i32;
        let trunc = (hv as i32 + ((zv as i32 * (t - hv as i32)) >> 15)).clamp(-32767, 32767);
        th.mutant(trunc as f64, reference, b);
        let r8 = (reference / 256.0).clamp(-127.0, 127.0);
        let b8 = 0.5 + b / 256.0;
        t8.check(out8 as f64, r8, b8, what);
        t8.mutant(((out as i32) >> 8).clamp(-127, 127) as f64, r8, b8);
    };
    let codes: Vec<i16> = (i16::MIN..=i16::MAX).collect();
    let n = codes.len();
    let gates: [i16; 12] = [
        0, 1, 2, 3, 100, 4096, 16383, 16384, 16385, 30000, 32766, 32767,
    ];
    let states: [i16; 14] = [
        -32768, -32767, -32766, -20000, -129, -128, -1, 0, 1, 127, 128, 4097, 32766, 32767,
    ];
    let mut h8 = vec![0i8; n];
    for &zv in &gates {
        for &hv in &states {
            let mut h = vec![hv; n];
            let z = vec![zv; n];
            gru_update_q8(&mut h, &z, &codes, &mut h8).unwrap();
            // Every code at the extreme gates and states, every 7th elsewhere (to
            // keep the qemu-arm run short).
            let every = [1, 32766, 32767].contains(&zv) && [-32768, 0, 32767].contains(&hv);
            let stride = if every { 1 } else { 7 };
            for i in (0..n).step_by(stride) {
                one(hv, zv, codes[i], h[i], h8[i]);
            }
        }
    }
    let mut rng = Rng(0x5eed_0002);
    let m = 1 << 16;
    let h0: Vec<i16> = (0..m).map(|_| rng.int(-32767, 32767) as i16).collect();
    let z: Vec<i16> = (0..m).map(|_| rng.int(0, 32767) as i16).collect();
    let q: Vec<i16> = (0..m).map(|_| rng.int(-32768, 32767) as i16).collect();
    let (mut h, mut h8) = (h0.clone(), vec![0i8; m]);
    gru_update_q8(&mut h, &z, &q, &mut h8).unwrap();
    for i in 0..m {
        one(h0[i], z[i], q[i], h[i], h8[i]);
    }
    th.finish();
    t8.finish();
}

// ---------------------------------------------------------------------------
// Residual output
// ---------------------------------------------------------------------------

/// Derivation (`add_relu_q8` against `relu(x s_x + y s_y)` requantized to `s_out`,
/// i.e. `clamp((x s_x + y s_y) / s_out, 0, 127)` output steps, with the exporter's
/// multipliers `mx = round(2^16 s_x / s_out)`, `my` likewise):
/// the code computes `floor((x mx + y my) / 2^16 + 1/2)` exactly (i64), within
/// 1/2 step of `(x mx + y my) / 2^16`; that is
/// `(|x| |mx - 2^16 s_x / s_out| + |y| |my - 2^16 s_y / s_out|) / 2^16` (each
/// multiplier within 1/2 of its ideal: at most `254 / 2^17 = 0.0019` step) from
/// the real sum; ReLU and the clamp at 127 apply to both; plus the f64 rounding
/// of the reference (`(|x s_x| + |y s_y|) / s_out * 2^-50`). Bound:
/// `1/2 + (|x| dx + |y| dy) / 2^16 + ...`, a formula of the three scales.
/// Exhaustive over all 256 x 256 int8 pairs (-128 and 127 included) for scale
/// triples with exact and inexact multipliers, ties (`s_x = s_y = s_out / 2`),
/// outputs that clamp at 127 (`s_x / s_out` = 10, 128) and large multipliers.
/// Mutant: no rounding constant (`>> 16` of the bare sum). Exact check of the
/// tie rule (toward +infinity) where the multipliers are exact.
#[test]
fn add_relu_q8_against_float() {
    let configs: [(f64, f64, f64); 9] = [
        (0.02, 0.03, 0.05),
        (1.0 / 127.0, 1.0 / 127.0, 2.0 / 127.0),
        (0.5, 0.5, 1.0),
        (0.013, 0.071, 0.04),
        (0.1, 0.1, 0.01),
        (0.011, 0.9, 0.007),
        (1.0, 1.0, 1.0),
        (0.003, 0.05, 0.5),
        (0.2, 0.01, 2e-4),
    ];
    let mut t = Tally::new("add_relu_q8", "int8 step", 1.0);
    let xs: Vec<i8> = (0..65536).map(|i| (i >> 8) as u8 as i8).collect();
    let ys0: Vec<i8> = (0..65536).map(|i| i as u8 as i8).collect();
    for &(sx, sy, so) in &configs {
        let (ix, iy) = (65536.0 * sx / so, 65536.0 * sy / so);
        let (mx, my) = (ix.round() as i32, iy.round() as i32);
        let (dx, dy) = ((mx as f64 - ix).abs(), (my as f64 - iy).abs());
        assert!(dx <= 0.5 && dy <= 0.5);
        let mut ys = ys0.clone();
        add_relu_q8(&xs, &mut ys, mx, my).unwrap();
        for i in 0..65536 {
            let (x, y) = (xs[i] as f64, ys0[i] as f64);
            let v = (x * sx + y * sy) / so;
            let reference = v.clamp(0.0, 127.0);
            let b = 0.5
                + (x.abs() * dx + y.abs() * dy) / 65536.0
                + (x.abs() * sx + y.abs() * sy) / so * pow2(-50);
            let what = || format!("x {x} y {y} scales {sx} {sy} -> {so} (mx {mx} my {my})");
            t.check(ys[i] as f64, reference, b, what);
            let s = xs[i] as i64 * mx as i64 + ys0[i] as i64 * my as i64;
            t.mutant((s >> 16).clamp(0, 127) as f64, reference, b);
            if dx == 0.0 && dy == 0.0 && (v - v.round()).abs() == 0.5 {
                assert_eq!(
                    ys[i] as f64,
                    (v + 0.5).floor().clamp(0.0, 127.0),
                    "tie {x} {y}"
                );
            }
        }
    }
    t.finish();
}

// ---------------------------------------------------------------------------
// Initial hidden state
// ---------------------------------------------------------------------------

/// Derivation (`Q8::tanh_init` against `h = tanh(x s)` for an int8 `x` of scale
/// `s`, `h8 = 128 h` as int8): it requantizes `x` to Q3.12 with `hidden_rq =
/// from_scale(4096 s)` (as the exporter writes it), `a = to_i16(x)`, then
/// `h = tanh_q(a)`, `h8 = q15_to_i8(h)`. With `A = 4096 x s`, `|a - A| <= E =
/// requant_bound(x)` before the clamp to `[-32767, 32767]`, so `a` is an integer
/// of `clamp([A - E, A + E])`. Then
/// `|h - 32768 tanh(x s)| <= max_a Bt(a) + 32768 D S` Q0.15 steps, `Bt` the table
/// bound, `D` the largest `|a / 4096 - x s|` over those `a` and `S` the largest
/// `sech^2` between them and `x s` (mean value theorem; `S = 1` when the interval
/// holds 0: `D S <= (1/2) / 4096`, 4 Q0.15 steps; far smaller where Q3.12
/// saturates at 8, `sech^2(8) = 4.5e-7`). `h8`: `1/2 + that / 256` int8 steps
/// against `clamp(128 tanh(x s), -127, 127)`. Every int8 `x` (-128 and 127
/// included), both context convolutions, scales from `1e-4` to `1` (`127 s > 8`:
/// Q3.12 saturates). Mutant: `q15_to_i8` truncating.
#[test]
fn tanh_init_against_float() {
    let tb = table_bounds(Fun::Tanh);
    let scales = [
        1e-4,
        1.0 / 127.0,
        0.01,
        0.03,
        8.0 / 127.0,
        0.07,
        0.1,
        0.5,
        1.0,
    ];
    let mut th = Tally::new("Q8::tanh_init h", "Q0.15 step", 1.0 / Q15);
    let mut t8 = Tally::new("Q8::tanh_init h8", "int8 step", 1.0 / 128.0);
    let sech2 = |v: f64| 1.0 / v.cosh().powi(2);
    for &s in &scales {
        let rq = Requant::from_scale(Q12 * s).unwrap();
        for which in 0..2 {
            // The other context's rescale is valid but unused.
            let mut hidden_rq = [Requant { m: 1, sh: 62 }; 2];
            hidden_rq[which] = rq;
            let q = QParams {
                hidden_rq,
                ..QParams::default()
            };
            for x in -128i32..=127 {
                let (h, h8) = Q8::tanh_init(&q, which, x as i8);
                let u = x as f64 * s;
                let e = requant_bound(&rq, Q12 * s, x as f64);
                let lo = (Q12 * u - e).clamp(-32767.0, 32767.0).ceil() as i32;
                let hi = (Q12 * u + e).clamp(-32767.0, 32767.0).floor() as i32;
                assert!(lo <= hi);
                let (al, ah) = (lo as f64 / Q12, hi as f64 / Q12);
                let d = (al - u).abs().max((ah - u).abs());
                let (l, r) = (al.min(u), ah.max(u));
                let dist0 = if l <= 0.0 && r >= 0.0 {
                    0.0
                } else {
                    l.abs().min(r.abs())
                };
                let bt = (lo..=hi)
                    .map(|a| tb[(a + 32768) as usize])
                    .fold(0.0, f64::max);
                let b = bt + Q15 * d * sech2(dist0) + ETA;
                let reference = Q15 * u.tanh();
                let what = || format!("x {x} scale {s} which {which}");
                th.check(h as f64, reference, b, what);
                let r8 = (reference / 256.0).clamp(-127.0, 127.0);
                let b8 = 0.5 + b / 256.0;
                t8.check(h8 as f64, r8, b8, what);
                t8.mutant(((h as i32) >> 8).clamp(-127, 127) as f64, r8, b8);
            }
        }
    }
    th.finish();
    t8.finish();
}
