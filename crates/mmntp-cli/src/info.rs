//! `mmntp info`: what a checkpoint holds.

use std::path::PathBuf;

use clap::Args;
use mmntp_nn::load_checkpoint;

use mmntp_cli::glue;

#[derive(Args, Debug)]
#[command(after_help = "\
Checkpoints are safetensors files whose tensor names are the PyTorch MMnTP's state_dict names \
(metadata `format: pt`), so `torch.nn.Module.load_state_dict(safetensors.torch.load_file(f), \
strict=True)` reads them directly and a PyTorch state_dict saved with safetensors loads here: \
no export/import step is needed. The model configuration and normalisation statistics are \
in the file's metadata (`mmntp.config`, `mmntp.normalisation`).")]
pub struct InfoArgs {
    /// Model checkpoint (`.safetensors`).
    checkpoint: PathBuf,
}

pub fn run(args: &InfoArgs) -> Result<(), String> {
    let ckpt = load_checkpoint(&args.checkpoint).map_err(|e| e.to_string())?;
    let bytes = std::fs::metadata(&args.checkpoint)
        .map_err(|e| format!("{}: {e}", args.checkpoint.display()))?
        .len();
    let c = &ckpt.config;
    let n = &ckpt.normalisation;
    println!("checkpoint   {}", args.checkpoint.display());
    if let Some(name) = crate::train::run_name(&args.checkpoint) {
        println!("run name     {name}");
    }
    println!("model        {}", glue::model_name(c));
    println!(
        "file size    {bytes} bytes ({:.2} MiB)",
        bytes as f64 / (1 << 20) as f64
    );
    println!("parameters   {}", c.parameter_count());
    println!("tensors      {}", ckpt.params.iter().count());
    println!(
        "config       d_model {}, heads {}, ff {}, layers {}, modes {}, variant {:?}",
        c.d_model, c.heads, c.ff, c.layers, c.modes, c.variant
    );
    println!(
        "             features {}, obs_len {}, pred_len {}, change_periods {}, man_hidden {}, dropout {}, layer_norm_eps {}",
        c.features, c.obs_len, c.pred_len, c.change_periods, c.man_hidden, c.dropout, c.layer_norm_eps
    );
    println!("normalisation (min-max of the training split)");
    let names = mmntp_data::FEATURE_NAMES;
    for (f, (lo, hi)) in n.input_min.iter().zip(&n.input_max).enumerate() {
        let name = names.get(f).copied().unwrap_or("?");
        println!("  {f:>2} {name:<28} [{lo:>10.4}, {hi:>10.4}]");
    }
    for (c, name) in ["target d_lat (m)", "target d_long (m)"].iter().enumerate() {
        println!(
            "     {name:<28} [{:>10.4}, {:>10.4}]",
            n.target_min[c], n.target_max[c]
        );
    }
    Ok(())
}
