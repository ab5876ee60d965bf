//! Enables the Cortex-M DSP kernels (`SXTB16` / `SMLAD` through inline `asm!`) on
//! targets whose architecture always has the DSP extension: ARMv7E-M
//! (`thumbv7em-*`: Cortex-M4, M7). Rust's `target_feature = "dsp"` is unstable, so
//! the choice is made here and passed on as `cfg(corrdepth_dsp)`. The `dsp` Cargo
//! feature forces it on for other Arm targets with the extension (e.g. a
//! Cortex-M33 with DSP on `thumbv8m.main-*`, or `armv7-*` Linux, where CI runs the
//! kernel tests under qemu-arm).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(corrdepth_dsp)");
    println!("cargo::rerun-if-env-changed=TARGET");
    let target = std::env::var("TARGET").unwrap_or_default();
    let forced = std::env::var_os("CARGO_FEATURE_DSP").is_some();
    let arm = target.starts_with("thumb") || target.starts_with("armv7");
    if target.starts_with("thumbv7em") || (forced && arm) {
        println!("cargo::rustc-cfg=corrdepth_dsp");
    }
}
