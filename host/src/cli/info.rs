//! `corrdepth info`: parameters and multiply-accumulates per stage of a spec.

use anyhow::Result;
use corrdepth_core::spec::{conv_macs, corr_macs, layers, param_count, Layer, Spec};
use corrdepth_core::Precision;
use corrdepth_host::weights::spec_by_name;

#[derive(clap::Args)]
pub struct InfoArgs {
    /// `tiny` or `paper`.
    #[arg(long, default_value = "tiny")]
    spec: String,
    /// List every layer with its tensor name and shape.
    #[arg(long)]
    layers: bool,
}

pub fn run(args: &InfoArgs) -> Result<()> {
    let spec = spec_by_name(&args.spec)?;
    let all = layers(&spec);
    println!(
        "spec `{}`: {}x{} input, {} source views, {} flow + {} depth iterations, {:?} GRU",
        args.spec, spec.width, spec.height, spec.views, spec.flow_iters, spec.depth_iters, spec.gru
    );
    let kernel = match corrdepth_host::corenet::fastest_kernel() {
        corrdepth_core::Kernel::SimdDot(_) => "SIMD with the int8 dot-product instruction (SDOT)",
        _ => "SIMD",
    };
    println!("core kernels on this CPU: {kernel}");
    print_stages(&spec, &all);
    print_precisions(&spec);
    if args.layers {
        println!();
        for layer in all.iter() {
            println!(
                "{:<22} weight [{}, {}, {}, {}] stride {} at 1/{} runs {:?}",
                layer.name,
                layer.cout,
                layer.cin,
                layer.kh,
                layer.kw,
                layer.stride,
                layer.out_div,
                layer.runs
            );
        }
    }
    Ok(())
}

/// Parameters and MACs per stage, the correlations and the total.
fn print_stages(spec: &Spec, all: &[Layer]) {
    println!(
        "{:<8} {:>12} {:>16}",
        "stage", "parameters", "MACs/inference"
    );
    let mut stages: Vec<&str> = Vec::new();
    for layer in all.iter() {
        if !stages.contains(&layer.stage()) {
            stages.push(layer.stage());
        }
    }
    for stage in &stages {
        let in_stage = || all.iter().filter(|layer| layer.stage() == *stage);
        let parameters: u64 = in_stage().map(|layer| layer.params()).sum();
        let macs: u64 = in_stage().map(|layer| layer.macs(spec)).sum();
        println!("{stage:<8} {parameters:>12} {macs:>16}");
    }
    println!("{:<8} {:>12} {:>16}", "corr", 0, corr_macs(spec));
    println!(
        "{:<8} {:>12} {:>16}",
        "total",
        param_count(spec),
        conv_macs(spec) + corr_macs(spec)
    );
}

/// The core's arena and the weights file's size per precision.
fn print_precisions(spec: &Spec) {
    println!("core arena (Engine::arena_len) and weights file per precision:");
    for precision in [Precision::F32, Precision::F16, Precision::Q8] {
        let weight_bytes = match precision {
            Precision::F32 => 4 * param_count(spec),
            Precision::F16 => 2 * param_count(spec),
            Precision::Q8 => param_count(spec),
        };
        println!(
            "  {:<4} arena {:>12} bytes   weights about {:>10} bytes (+ table and, for q8, per-channel parameters)",
            precision.name(),
            corrdepth_core::Engine::arena_len(spec, precision),
            weight_bytes
        );
    }
}
