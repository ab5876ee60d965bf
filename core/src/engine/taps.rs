//! Stage tensors shown to a caller during a run: [`Taps`].
//!
//! Names (see [`super`]'s docs for the full list): each convolution output is
//! named by its layer, residual blocks by their prefix (`fnet.b1` ...), per-pixel
//! lookups `flow.corr` / `depth.corr`, and the geometric state `flow`,
//! `depth.init`, `logd.init`, `logd`, `up.sN.logd`, `up.sN.out`.

use half::f16;

/// A tap's data.
#[derive(Clone, Copy)]
pub enum TapData<'a> {
    /// f32 values.
    F32(&'a [f32]),
    /// IEEE half values.
    F16(&'a [f16]),
    /// int8 values and their scale (`value = q * scale`; 0 = unknown).
    I8(&'a [i8], f32),
    /// int16 values and their scale.
    I16(&'a [i16], f32),
}

impl TapData<'_> {
    /// Elements.
    pub fn len(&self) -> usize {
        match self {
            TapData::F32(v) => v.len(),
            TapData::F16(v) => v.len(),
            TapData::I8(v, _) => v.len(),
            TapData::I16(v, _) => v.len(),
        }
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` as a real value.
    pub fn get(&self, i: usize) -> f32 {
        match self {
            TapData::F32(v) => v[i],
            TapData::F16(v) => v[i].to_f32(),
            TapData::I8(v, s) => v[i] as f32 * s,
            TapData::I16(v, s) => v[i] as f32 * s,
        }
    }
}

/// One stage tensor shown to [`Taps`].
#[derive(Clone, Copy)]
pub struct Tap<'a> {
    /// Stage or layer name (module docs).
    pub name: &'static str,
    /// View (image index for encoders, 0 = reference; source view for flow).
    pub view: u8,
    /// Iteration (0 where there is none).
    pub iter: u8,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Channels (HWC).
    pub c: usize,
    /// The values.
    pub data: TapData<'a>,
}

/// Receives stage tensors during [`super::Engine::run`].
pub trait Taps {
    /// Called once per tensor (see the module docs for the names).
    fn tap(&mut self, t: &Tap<'_>);
    /// Whether taps are wanted at all (lets the engine skip work only taps need).
    fn wants(&self) -> bool {
        true
    }
}

/// No taps.
pub struct NoTaps;
impl Taps for NoTaps {
    fn tap(&mut self, _: &Tap<'_>) {}
    fn wants(&self) -> bool {
        false
    }
}

/// Where a tensor belongs: its view and iteration.
#[derive(Clone, Copy, Debug, Default)]
pub struct At {
    /// View (see [`Tap::view`]).
    pub view: usize,
    /// Iteration (see [`Tap::iter`]).
    pub iter: usize,
}

impl At {
    /// View `view`, no iteration.
    pub const fn view(view: usize) -> Self {
        At { view, iter: 0 }
    }
}

/// Shows `data` (`height x width x channels`, HWC) to `taps` as `name`.
pub fn show(
    taps: &mut dyn Taps,
    name: &'static str,
    at: At,
    [height, width, channels]: [usize; 3],
    data: TapData<'_>,
) {
    taps.tap(&Tap {
        name,
        view: at.view as u8,
        iter: at.iter as u8,
        h: height,
        w: width,
        c: channels,
        data,
    });
}
