//! corrdepth on a Cortex-M4F / M7 under QEMU: the `tiny` q8 network on the
//! bundled scene `fixtures/scenes/scene_000042`, everything static.
//!
//! - Weights (`fixtures/weights/tiny-q8.cdw`), the scene's images and cameras
//!   (`fixtures/golden/scene_000042/input.bin`) and its ground-truth depth are in
//!   flash (`include_bytes!`).
//! - The arena is a `static` of exactly `Stream::arena_len(&Spec::TINY, Q8, 2)`
//!   bytes: a streaming ring of two encoded frames plus the engine's arena (the
//!   one-shot run uses the same buffer).
//! - Prints over semihosting: the digest of the depth buffer (FNV-1a 64 of its
//!   little-endian f32 bytes, the same as the host's `q8.digest`), AbsRel against
//!   the ground truth, instructions per stage, instructions per multiply-accumulate
//!   and per tap (layer), the instructions of the q8 3x3 convolution (DSP and scalar
//!   kernels), sizes and the peak stack;
//!   then the same frame streamed (its two sources encoded beforehand into the
//!   ring): the instructions of that frame alone and its digest, which must equal
//!   the one-shot digest.
//!   With the `defmt` feature the same lines go out as defmt frames (decode them
//!   with `defmt-print -e <ELF>`).
//!
//! Instructions are counted with QEMU's `-icount shift=0` (one instruction = 1 ns of
//! virtual time) on the CMSDK APB timer 0 at 0x4000_0000, clocked at 25 MHz:
//! `instructions = ticks * 40`. QEMU counts instructions, not cycles: a real
//! Cortex-M4 takes about 1-2 cycles per instruction here (loads, multiplies and
//! taken branches cost more), and the board's memory wait states are not modelled.
#![no_std]
#![no_main]

use core::fmt::Write as _;
use core::ptr::{addr_of, addr_of_mut};
use corrdepth_core::engine::stream::Stream;
use corrdepth_core::engine::{Input, NoTaps, Tap, Taps};
use corrdepth_core::fixture;
use corrdepth_core::nn::conv::{conv_q8_scratch_len, conv_q8_wide_len};
use corrdepth_core::nn::{conv_q8, ConvShape, Part, QOut, Requant};
use corrdepth_core::spec::Spec;
use corrdepth_core::weights::Aligned;
use corrdepth_core::{Engine, Kernel, Precision};
use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
#[cfg(not(feature = "defmt"))]
use cortex_m_semihosting::hio;

static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!("../../fixtures/weights/tiny-q8.cdw"));
static INPUT: &[u8] = include_bytes!("../../fixtures/golden/scene_000042/input.bin");
static GT: &Aligned<[u8]> = &Aligned(*include_bytes!(
    "../../fixtures/scenes/scene_000042/frames/000.depth.npy"
));

const W: usize = 160;
const H: usize = 128;
/// Frames the streaming ring holds.
const KEYFRAMES: usize = 2;
const ARENA_LEN: usize = Stream::arena_len(&Spec::TINY, Precision::Q8, KEYFRAMES);

static mut ARENA: [u8; ARENA_LEN] = [0; ARENA_LEN];
static mut DEPTH: [f32; W * H] = [0.0; W * H];

#[cfg(not(feature = "defmt"))]
struct Out;
#[cfg(not(feature = "defmt"))]
impl core::fmt::Write for Out {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        match hio::hstdout() {
            Ok(mut o) => o.write_str(s),
            Err(_) => Err(core::fmt::Error),
        }
    }
}

/// Prints one line: plain text over semihosting, or with the `defmt` feature the
/// same line as one defmt frame (formatted here, sent as `{=str}`; lines past 256
/// bytes are cut there).
#[cfg(not(feature = "defmt"))]
macro_rules! say {
    ($($t:tt)*) => {{ let _ = writeln!(Out, $($t)*); }};
}

#[cfg(feature = "defmt")]
macro_rules! say {
    ($($t:tt)*) => {{
        let mut line = heapless::String::<256>::new();
        let _ = write!(line, $($t)*);
        defmt::println!("{=str}", line.as_str());
    }};
}

#[cfg(feature = "defmt")]
use defmt_semihosting as _;

/// CMSDK APB timer 0 (down counter at 25 MHz).
const TIMER: *mut u32 = 0x4000_0000 as *mut u32;
/// Instructions per timer tick at `-icount shift=0` (1 ns per instruction).
const INSN_PER_TICK: u64 = 40;

fn timer_start() {
    // SAFETY: the CMSDK timer's CTRL (0x0), VALUE (0x4), RELOAD (0x8) registers.
    unsafe {
        TIMER.add(2).write_volatile(u32::MAX);
        TIMER.add(1).write_volatile(u32::MAX);
        TIMER.write_volatile(1);
    }
}

fn ticks() -> u32 {
    // SAFETY: reading the timer's VALUE register.
    u32::MAX - unsafe { TIMER.add(1).read_volatile() }
}

fn insns(from: u32, to: u32) -> u64 {
    to.wrapping_sub(from) as u64 * INSN_PER_TICK
}

/// Most distinct tap names the per-layer profile keeps (tiny has 77).
const MAX_TAPS: usize = 96;

/// Records the timer at the end of each stage (from the engine's taps), and per
/// tap name the instructions since the previous tap (summed over views and
/// iterations): a convolution's tap closes the work that produced its output.
struct Stages {
    marks: [(&'static str, u32); 12],
    n: usize,
    views: u8,
    depth_iters: u8,
    layers: [(&'static str, u64); MAX_TAPS],
    n_layers: usize,
    last: u32,
}

impl Stages {
    /// Adds the instructions since the previous tap to `name`'s total.
    fn account(&mut self, name: &'static str) {
        let t = ticks();
        let spent = insns(self.last, t);
        self.last = t;
        // The per-pixel lookup taps repeat one name hundreds of times: try the
        // last entry first, so the profile costs a few instructions per tap.
        let last = self.n_layers.checked_sub(1);
        let known = match last {
            Some(i) if core::ptr::eq(self.layers[i].0, name) => Some(i),
            _ => self.layers[..self.n_layers]
                .iter()
                .position(|(n, _)| *n == name),
        };
        match known {
            Some(i) => self.layers[i].1 += spent,
            None if self.n_layers < MAX_TAPS => {
                self.layers[self.n_layers] = (name, spent);
                self.n_layers += 1;
            }
            None => {}
        }
    }

    fn mark(&mut self, name: &'static str) {
        if self.n < self.marks.len() {
            let t = ticks();
            self.marks[self.n] = (name, t);
            self.n += 1;
        }
    }
}

impl Taps for Stages {
    fn wants(&self) -> bool {
        false
    }
    fn tap(&mut self, t: &Tap<'_>) {
        self.account(t.name);
        match t.name {
            "flow.ctx" => self.mark("context encoder (cnet)"),
            "fnet.out" if t.view == self.views => self.mark("feature encoder (fnet, 3 images)"),
            "corr.pyramid" if t.view as usize + 1 == self.views as usize => {
                self.mark("correlation pyramids (2 views)")
            }
            "depth.init" => self.mark("flow init (3 iters x 2 views) + triangulation"),
            "logd" if t.iter + 1 == self.depth_iters => self.mark("depth refinement (4 iters)"),
            "up.s1.out" => self.mark("upsampling stage 1 (1/4)"),
            "up.s2.out" => self.mark("upsampling stage 2 (1/2)"),
            "up.s3.fuse1" => self.mark("upsampling stage 3 fuse1"),
            "up.s3.out" => self.mark("upsampling stage 3 (full resolution)"),
            _ => {}
        }
    }
}

/// AbsRel of `d` against the `.npy` ground truth (valid pixels: finite, > 0).
fn abs_rel(d: &[f32]) -> f32 {
    let g = &GT.0;
    let hl = u16::from_le_bytes([g[8], g[9]]) as usize;
    let data = &g[10 + hl..];
    let (mut s, mut n) = (0.0f32, 0u32);
    for (x, b) in d.iter().zip(data.chunks_exact(4)) {
        let t = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        if t.is_finite() && t > 0.0 {
            s += (x - t).abs() / t;
            n += 1;
        }
    }
    if n > 0 {
        s / n as f32
    } else {
        f32::NAN
    }
}

extern "C" {
    static __sheap: u8;
    static _stack_start: u8;
}

const PAINT: u32 = 0xC0DE_D00D;

/// Paints the free stack (from the end of .bss to just below the current stack
/// pointer) so that the peak use can be measured afterwards.
fn paint_stack() {
    let lo = addr_of!(__sheap) as usize;
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = (lo + 3) & !3;
    while p + 64 < sp {
        // SAFETY: between the end of .bss and the live stack: unused memory.
        unsafe { (p as *mut u32).write_volatile(PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top down to the lowest overwritten word.
fn peak_stack() -> usize {
    let lo = (addr_of!(__sheap) as usize + 3) & !3;
    let top = addr_of!(_stack_start) as usize;
    let mut p = lo;
    // SAFETY: reading the painted region.
    while p < top && unsafe { (p as *const u32).read_volatile() } == PAINT {
        p += 4;
    }
    top - p
}

// The q8 3x3 convolution micro-benchmarks, in the arena (free once the
// inference is done): 20x16, 24 -> 24 channels (a depth-GRU sized layer), with
// both kernels, and 80x64, 12 -> 12 (`fnet.b1.conv1`), the DSP kernel only.
const CB: ConvShape = ConvShape {
    h: 16,
    w: 20,
    cin: 24,
    cout: 24,
    kh: 3,
    kw: 3,
    stride: 1,
};
const CB_FEW: ConvShape = ConvShape {
    h: 64,
    w: 80,
    cin: 12,
    cout: 12,
    kh: 3,
    kw: 3,
    stride: 1,
};

/// One q8 convolution of shape `cb` on pseudo-random data in `arena`:
/// (instructions, MACs). With `wide`, the scratch has room for the weights
/// widened once (`conv_q8_wide_len`), as the engine's has for its smaller layers.
fn conv_bench(k: Kernel, cb: &ConvShape, wide: bool, arena: &mut [u8]) -> Option<(u64, u64)> {
    let nx = cb.h * cb.w * cb.cin;
    let nw = cb.weight_len();
    let ns = conv_q8_scratch_len(cb) + if wide { conv_q8_wide_len(cb) } else { 0 };
    let lead = arena.as_ptr().align_offset(16);
    let (x, rest) = arena[lead..].split_at_mut(nx);
    let (w, rest) = rest.split_at_mut(nw);
    let (out, rest) = rest.split_at_mut(cb.out_h() * cb.out_w() * cb.cout);
    let off = rest.as_ptr().align_offset(16);
    let scratch = corrdepth_core::arena::cast_mut::<i16>(&mut rest[off..], ns).ok()?;
    // SAFETY-free reinterpretation of bytes as int8 through casts below.
    let x = corrdepth_core::arena::cast_mut::<i8>(x, nx).ok()?;
    let w = corrdepth_core::arena::cast_mut::<i8>(w, nw).ok()?;
    let out = corrdepth_core::arena::cast_mut::<i8>(out, cb.out_h() * cb.out_w() * cb.cout).ok()?;
    let mut s = 12345u32;
    for v in x.iter_mut().chain(w.iter_mut()) {
        s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        *v = ((s >> 24) as i32 - 128).clamp(-127, 127) as i8;
    }
    let bias = [100i32; 24];
    let rq = [Requant::from_scale(1.0 / 256.0)?; 24];
    let (bias, rq) = (bias.get(..cb.cout)?, rq.get(..cb.cout)?);
    let t0 = ticks();
    conv_q8(
        k,
        cb,
        &[Part {
            data: &x[..],
            c: cb.cin,
        }],
        w,
        bias,
        rq,
        QOut::I8 { out, relu: true },
        scratch,
    )
    .ok()?;
    let t1 = ticks();
    let macs = (cb.out_h() * cb.out_w() * cb.cout * cb.row_len()) as u64;
    Some((insns(t0, t1), macs))
}

fn run() -> Result<(), &'static str> {
    paint_stack();
    timer_start();
    let board = if cfg!(feature = "an500") {
        "mps2-an500 (Cortex-M7)"
    } else {
        "mps2-an386 (Cortex-M4F)"
    };
    say!("corrdepth firmware on {board}");
    say!("(instruction counts assume QEMU -icount shift=0; without it they are timer ticks x 40)");
    // Borrowed where it was built: the engine (about 9 KB) is never copied.
    let built = Engine::with_spec(&WEIGHTS.0, &Spec::TINY);
    let engine = built.as_ref().map_err(|_| "weights rejected")?;
    let fixture = fixture::parse(INPUT).map_err(|_| "bad input.bin")?;
    let (cams, imgs) = (&fixture.cameras, &fixture.images[..]);
    // SAFETY: single-threaded firmware; the statics are borrowed once, here.
    let (arena, depth) = unsafe { (&mut *addr_of_mut!(ARENA), &mut *addr_of_mut!(DEPTH)) };
    let benches = [
        ("dsp", Kernel::Simd, &CB, false),
        ("dsp-wide", Kernel::Simd, &CB, true),
        ("scalar", Kernel::Scalar, &CB, false),
        ("dsp", Kernel::Simd, &CB_FEW, false),
        ("dsp-wide", Kernel::Simd, &CB_FEW, true),
    ];
    for (name, k, cb, wide) in benches {
        let (i, m) = conv_bench(k, cb, wide, &mut arena[..]).ok_or("conv bench failed")?;
        say!(
            "conv3x3 q8 {name} {}x{}x{}->{}: {i} instructions for {m} MACs = {:.3} instructions/MAC",
            cb.w,
            cb.h,
            cb.cin,
            cb.cout,
            i as f32 / m as f32
        );
    }
    if cfg!(feature = "kernels-only") {
        return Ok(());
    }
    let mut stages = Stages {
        marks: [("", 0); 12],
        n: 0,
        views: 2,
        depth_iters: 4,
        layers: [("", 0); MAX_TAPS],
        n_layers: 0,
        last: 0,
    };
    let t0 = ticks();
    stages.last = t0;
    let st = engine
        .run(
            arena,
            &Input {
                images: imgs,
                cameras: cams,
            },
            depth,
            &mut stages,
        )
        .map_err(|_| "engine error")?;
    let t1 = ticks();
    say!("depth digest: {:016x}", fixture::digest(depth));
    say!("AbsRel vs ground truth: {:.5}", abs_rel(depth));
    say!("instructions per inference: {}", insns(t0, t1));
    let mut prev = t0;
    for &(name, t) in &stages.marks[..stages.n] {
        say!("  stage {name}: {}", insns(prev, t));
        prev = t;
    }
    say!("  stage rest (final exp, bookkeeping): {}", insns(prev, t1));
    for &(name, spent) in &stages.layers[..stages.n_layers] {
        say!("  layer {name}: {spent}");
    }
    say!("triangulation: {} valid of 320", st.triangulation.valid);
    say!("weights bytes: {}", WEIGHTS.0.len());
    say!("arena bytes: {} (plan {})", ARENA_LEN, st.arena_used);
    say!("peak stack bytes: {}", peak_stack());
    stream(engine, &fixture, arena, depth)
}

/// The fixture's reference frame streamed: its sources encoded into the ring
/// first (as earlier frames of a video would have been), then the frame itself.
fn stream(
    engine: &Engine<'_>,
    fixture: &fixture::FixtureInput<'_>,
    arena: &mut [u8],
    depth: &mut [f32],
) -> Result<(), &'static str> {
    let mut ring = Stream::new(engine, arena, KEYFRAMES).map_err(|_| "stream arena")?;
    let images = &fixture.images;
    let t0 = ticks();
    ring.add(1, images[1]).map_err(|_| "stream add")?;
    ring.add(2, images[2]).map_err(|_| "stream add")?;
    let t1 = ticks();
    ring.estimate(
        images[0],
        &fixture.cameras,
        &[1, 2],
        Some(3),
        depth,
        &mut NoTaps,
    )
    .map_err(|_| "stream estimate")?;
    let t2 = ticks();
    say!("stream digest: {:016x}", fixture::digest(depth));
    say!("instructions per streamed frame: {}", insns(t1, t2));
    say!(
        "instructions to encode a source frame: {}",
        insns(t0, t1) / 2
    );
    Ok(())
}

#[entry]
fn main() -> ! {
    match run() {
        Ok(()) => debug::exit(debug::EXIT_SUCCESS),
        Err(e) => {
            say!("error: {e}");
            debug::exit(debug::EXIT_FAILURE)
        }
    }
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    say!("panic: {info}");
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
