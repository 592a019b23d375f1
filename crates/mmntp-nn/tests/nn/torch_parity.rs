//! Weights move both ways between this crate and PyTorch: a Rust checkpoint loads into the
//! PyTorch MMnTP of `python/torch_parity.py` (module names of the reference) and predicts the
//! same numbers, and a torch `state_dict` saved as safetensors loads here and predicts the same.
//! Skips with a note where `python3 -c 'import torch'` fails.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use mmntp_nn::layers::ForwardCtx;
use mmntp_nn::loss::{loss, Batch};
use mmntp_nn::{MmntpModel, MtpWinner, TimeLoss, TrajReduction};

use mmntp_nn::{
    load_checkpoint, save_checkpoint, ModelConfig, Normalisation, ParamStore, Predictor, Variant,
};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/python/torch_parity.py");

fn torch_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import torch, safetensors"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        mmntp_io::report_skip("python3 with torch and safetensors is not available");
    }
    ok
}

fn python(args: &[&str]) -> String {
    let out = Command::new("python3")
        .arg(SCRIPT)
        .args(args)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "torch_parity.py {args:?} failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Predicts with the Rust path on the windows file and writes the `--raw` output JSON.
fn rust_predict(checkpoint: &Path, windows: &Path, out: &Path) {
    #[derive(serde::Deserialize)]
    struct Windows {
        windows: Vec<Vec<Vec<f32>>>,
        last_displacements: Vec<[f32; 2]>,
    }
    let ckpt = load_checkpoint(checkpoint).unwrap();
    let w: Windows = serde_json::from_str(&std::fs::read_to_string(windows).unwrap()).unwrap();
    let flat: Vec<f32> = w.windows.iter().flatten().flatten().copied().collect();
    let preds = Predictor::new(&ckpt, 1)
        .predict(&flat, &w.last_displacements)
        .unwrap();
    // The record `mmntp predict --raw` writes (its type lives in the CLI), per target.
    let records: Vec<_> = preds
        .iter()
        .map(|p| {
            let per_mode = |f: &dyn Fn(&mmntp_nn::ModePrediction) -> serde_json::Value| {
                p.modes.iter().map(f).collect::<Vec<_>>()
            };
            serde_json::json!({
                "modes": per_mode(&|m| m.mode.into()),
                "mode_probabilities": per_mode(&|m| m.probability.into()),
                "manoeuvre_types": per_mode(&|m| m.manoeuvre.types.clone().into()),
                "change_times": per_mode(&|m| m.manoeuvre.change_times.clone().into()),
                "step_manoeuvres": per_mode(&|m| m.step_manoeuvres.clone().into()),
                "gaussians": per_mode(&|m| serde_json::json!(m.gaussians)),
            })
        })
        .collect();
    std::fs::write(
        out,
        serde_json::to_string(&serde_json::json!({ "predictions": records })).unwrap(),
    )
    .unwrap();
}

/// Predicts with Rust for every checkpoint, then compares them all in one Python process
/// (importing torch dominates the test's time).
fn check(dir: &Path, ckpts: &[PathBuf]) {
    let windows = dir.join("in.json");
    // Deterministic pseudo-random normalised inputs (a multiplicative hash in [0, 1)).
    let value = |i: usize| ((i as u64).wrapping_mul(2_654_435_761) % 10_007) as f32 / 10_007.0;
    let wins: Vec<Vec<Vec<f32>>> = (0..3)
        .map(|b| {
            (0..15)
                .map(|t| (0..18).map(|f| value(b * 1000 + t * 18 + f)).collect())
                .collect()
        })
        .collect();
    let last: Vec<[f32; 2]> = (0..3).map(|b| [0.4 + 0.1 * value(b), 0.5]).collect();
    let json = serde_json::json!({ "windows": wins, "last_displacements": last });
    std::fs::write(&windows, json.to_string()).unwrap();
    let outs: Vec<PathBuf> = (0..ckpts.len())
        .map(|i| dir.join(format!("out{i}.json")))
        .collect();
    for (ckpt, out) in ckpts.iter().zip(&outs) {
        rust_predict(ckpt, &windows, out);
    }
    let mut args = vec![
        "compare".to_string(),
        "--windows".into(),
        windows.display().to_string(),
        "--tol".into(),
        "1e-4".into(),
    ];
    args.push("--checkpoint".into());
    args.extend(ckpts.iter().map(|p| p.display().to_string()));
    args.push("--rust-out".into());
    args.extend(outs.iter().map(|p| p.display().to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let report = python(&refs);
    println!("{report}");
    assert_eq!(
        report.matches("\"ok\": true").count(),
        ckpts.len(),
        "{report}"
    );
}

#[test]
fn rust_checkpoint_predicts_the_same_in_pytorch() {
    if !torch_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut ckpts = Vec::new();
    for (i, config) in [
        ModelConfig {
            d_model: 32,
            heads: 4,
            ff: 48,
            layers: 2,
            man_hidden: 40,
            ..ModelConfig::small()
        },
        ModelConfig {
            d_model: 32,
            heads: 2,
            ff: 16,
            modes: 3,
            variant: Variant::Mtp,
            ..ModelConfig::small()
        },
        ModelConfig {
            d_model: 16,
            heads: 2,
            ff: 16,
            modes: 2,
            change_periods: 3,
            pred_len: 20,
            ..ModelConfig::small()
        },
        // Predicted change times below 0 (biased below), under both decoding rules.
        ModelConfig {
            d_model: 16,
            heads: 2,
            ff: 16,
            modes: 3,
            change_time_decoding: mmntp_nn::ChangeTimeDecoding::Reference,
            ..ModelConfig::small()
        },
        ModelConfig {
            d_model: 16,
            heads: 2,
            ff: 16,
            modes: 3,
            change_time_decoding: mmntp_nn::ChangeTimeDecoding::NoChange,
            ..ModelConfig::small()
        },
    ]
    .into_iter()
    .enumerate()
    {
        let ckpt = dir.path().join(format!("rust{i}.safetensors"));
        let norm = Normalisation {
            target_min: [-0.4, 0.2],
            target_max: [0.4, 6.0],
            ..Normalisation::identity(18)
        };
        let mut store = ParamStore::init(&config, 5 + i as u64);
        if i >= 3 {
            // Raw change times about -2.5 (tau about -0.75) and mixed types, so the rule decides.
            let lay = mmntp_nn::manoeuvre::ManoeuvreLayout::new(&config);
            let bias = store
                .iter_mut()
                .find(|p| p.name == "dec_man_fc2.bias")
                .unwrap();
            for n in 0..config.modes {
                for p in 0..config.change_periods {
                    bias.data[lay.change_time(n, p)] = -2.5;
                }
                bias.data[lay.type_logits(n, 0)] = 4.0;
                bias.data[lay.type_logits(n, 1) + 1 + n % 2] = 4.0;
            }
        }
        save_checkpoint(&ckpt, &config, &norm, &store).unwrap();
        ckpts.push(ckpt);
    }
    // The two rules decode those outputs differently (LK against a lane change in period 0).
    let first_steps = |ckpt: &Path| {
        let c = load_checkpoint(ckpt).unwrap();
        let window: Vec<f32> = (0..15 * 18).map(common::value).collect();
        Predictor::new(&c, 1)
            .predict(&window, &[[0.5, 0.5]])
            .unwrap()[0]
            .modes[0]
            .step_manoeuvres
            .clone()
    };
    let (reference, no_change) = (first_steps(&ckpts[3]), first_steps(&ckpts[4]));
    assert_eq!(no_change[0], 0, "{no_change:?}");
    assert_ne!(reference[0], 0, "{reference:?}");
    check(dir.path(), &ckpts);
}

#[test]
fn pytorch_state_dict_loads_and_predicts_the_same_in_rust() {
    if !torch_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = ModelConfig {
        d_model: 64,
        heads: 4,
        ff: 32,
        ..ModelConfig::small()
    };
    let ckpt = dir.path().join("torch.safetensors");
    python(&[
        "export",
        "--config",
        &config.to_json(),
        "--out",
        ckpt.to_str().unwrap(),
        "--seed",
        "3",
    ]);
    let loaded = mmntp_nn::load_checkpoint_for(&ckpt, &config).unwrap();
    assert_eq!(loaded.params.numel(), config.parameter_count());
    check(dir.path(), &[ckpt]);
}

/// The training loss of the paper's and the reference's variants, computed independently in
/// PyTorch from the formulas (eq. 3, 7, 8 and TrajPred's `MTPM_loss`), in eval mode.
#[test]
fn training_losses_match_pytorch() {
    if !torch_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let base = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 12,
        man_hidden: 10,
        modes: 3,
        ..ModelConfig::small()
    };
    let configs = [
        base.clone(),
        ModelConfig {
            time_loss: TimeLoss::Reference,
            traj_reduction: TrajReduction::Mean,
            ..base.clone()
        },
        ModelConfig {
            time_loss: TimeLoss::NormalisedSquared,
            ..base.clone()
        },
        ModelConfig {
            variant: Variant::Mtp,
            ..base.clone()
        },
        ModelConfig {
            variant: Variant::Mtp,
            mtp_winner: MtpWinner::Normalised,
            traj_reduction: TrajReduction::Mean,
            ..base.clone()
        },
        ModelConfig {
            variant: Variant::Mtp,
            mtp_winner: MtpWinner::Reference,
            ..base.clone()
        },
    ];
    let norm = Normalisation {
        target_min: [-0.4, 0.2],
        target_max: [0.4, 6.0],
        ..Normalisation::identity(18)
    };
    for (i, config) in configs.iter().enumerate() {
        let ckpt = dir.path().join(format!("loss{i}.safetensors"));
        let store = ParamStore::init(config, 11 + i as u64);
        save_checkpoint(&ckpt, config, &norm, &store).unwrap();
        let samples = common::samples(config, 6, i);
        let refs: Vec<_> = samples.iter().collect();
        let batch = Batch::new(config, &refs).with_normalisation(&norm);
        let l = loss(
            &MmntpModel::new(config, &store),
            &batch,
            &ForwardCtx::eval(),
        );
        let json = serde_json::json!({
            "inputs": nested(&batch.inputs),
            "decoder_inputs": nested(&batch.decoder_inputs),
            "targets": nested(&batch.targets),
            "labels": batch.labels,
            "man_types": batch.man_types,
            "man_times": nested(&batch.man_times),
            "time_mask": nested(&batch.time_mask),
            "target_range": batch.target_range,
            "rust": {"trajectory": l.trajectory, "manoeuvre": l.manoeuvre, "total": l.total.item()},
        });
        let file = dir.path().join(format!("batch{i}.json"));
        std::fs::write(&file, json.to_string()).unwrap();
        let report = python(&[
            "loss",
            "--checkpoint",
            ckpt.to_str().unwrap(),
            "--batch",
            file.to_str().unwrap(),
        ]);
        println!("{report}");
        assert!(report.contains("\"ok\": true"), "{config:?}: {report}");
    }
}

/// A tensor as nested JSON arrays of its shape.
fn nested(t: &mmntp_tensor::Tensor) -> serde_json::Value {
    fn go(data: &[f32], shape: &[usize]) -> serde_json::Value {
        match shape {
            [] => serde_json::json!(data[0]),
            [n] => serde_json::json!(data[..*n]),
            [n, rest @ ..] => {
                let step = data.len() / n;
                serde_json::Value::Array(data.chunks(step).map(|c| go(c, rest)).collect())
            }
        }
    }
    go(t.data(), t.shape())
}
