//! One tiny q8 inference of the committed golden input with the SIMD kernel, for
//! instruction profiles under `qemu-arm -singlestep -d exec` (`scripts/arm-profile`).
//! On any target it prints the output's digest, which must equal
//! `fixtures/golden/scene_000042/q8.digest`.

use corrdepth_core::engine::{Input, NoTaps};
use corrdepth_core::fixture::{self, digest};
use corrdepth_core::weights::Aligned;
use corrdepth_core::{Engine, Kernel};

static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!("../../fixtures/weights/tiny-q8.cdw"));
static INPUT: &[u8] = include_bytes!("../../fixtures/golden/scene_000042/input.bin");

fn main() -> Result<(), corrdepth_core::Error> {
    let parsed = fixture::parse(INPUT)?;
    let images = parsed.images.to_vec();
    let mut engine = Engine::new(&WEIGHTS.0)?;
    engine.set_kernel(Kernel::Simd);
    // The arena on a 16-byte boundary, as the engine's plan assumes.
    let len = Engine::arena_len(engine.spec(), engine.precision());
    let mut bytes = vec![0u8; len + 16];
    let offset = (16 - bytes.as_ptr() as usize % 16) % 16;
    let mut depth = vec![0.0f32; 160 * 128];
    let input = Input {
        images: &images,
        cameras: &parsed.cameras,
    };
    engine.run(
        &mut bytes[offset..offset + len],
        &input,
        &mut depth,
        &mut NoTaps,
    )?;
    println!("{:016x}", digest(&depth));
    Ok(())
}
