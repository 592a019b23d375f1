//! `mmntp info`: what a checkpoint holds.

use std::path::PathBuf;

use std::fmt::Write;

use clap::Args;
use mmntp_nn::load_checkpoint;

use mmntp_cli::glue;

macro_rules! outln {
    ($out:expr, $($arg:tt)*) => {{
        let _ = writeln!($out, $($arg)*);
    }};
}

#[derive(Args, Debug)]
#[command(after_help = "\
Checkpoints are safetensors files whose tensor names are the PyTorch MMnTP's state_dict names \
(metadata `format: pt`), so `torch.nn.Module.load_state_dict(safetensors.torch.load_file(f), \
strict=True)` reads them directly: no export/import step is needed. The model configuration \
and normalisation statistics are in the file's metadata (`mmntp.config`, \
`mmntp.normalisation`); a PyTorch state_dict saved with that metadata (as \
crates/mmntp-nn/python/torch_parity.py does) loads here.")]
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
    let mut out = String::new();
    let n = &ckpt.normalisation;
    outln!(out, "checkpoint   {}", args.checkpoint.display());
    if let Some(name) = crate::train::run_name(&args.checkpoint) {
        outln!(out, "run name     {name}");
    }
    outln!(out, "model        {}", glue::model_name(c));
    outln!(
        out,
        "file size    {bytes} bytes ({:.2} MiB)",
        bytes as f64 / (1 << 20) as f64
    );
    outln!(out, "parameters   {}", c.parameter_count());
    outln!(out, "tensors      {}", ckpt.params.iter().count());
    outln!(
        out,
        "config       d_model {}, heads {}, ff {}, layers {}, modes {}, variant {:?}",
        c.d_model,
        c.heads,
        c.ff,
        c.layers,
        c.modes,
        c.variant
    );
    outln!(
        out,
        "             features {}, obs_len {}, pred_len {}, change_periods {}",
        c.features,
        c.obs_len,
        c.pred_len,
        c.change_periods
    );
    outln!(
        out,
        "             man_hidden {}, dropout {}, layer_norm_eps {}",
        c.man_hidden,
        c.dropout,
        c.layer_norm_eps
    );
    outln!(out, "normalisation (min-max of the training split)");
    let names = mmntp_data::FEATURE_NAMES;
    for (f, (lo, hi)) in n.input_min.iter().zip(&n.input_max).enumerate() {
        let name = names.get(f).copied().unwrap_or("?");
        outln!(out, "  {f:>2} {name:<28} [{lo:>10.4}, {hi:>10.4}]");
    }
    for (c, name) in ["target d_lat (m)", "target d_long (m)"].iter().enumerate() {
        outln!(
            out,
            "     {name:<28} [{:>10.4}, {:>10.4}]",
            n.target_min[c],
            n.target_max[c]
        );
    }
    crate::output::emit(&out)?;
    Ok(())
}

impl InfoArgs {
    /// What the command reads.
    pub fn inputs(&self) -> Vec<PathBuf> {
        vec![self.checkpoint.clone()]
    }
}
