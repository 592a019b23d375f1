//! Measurement noise on a finished recording: what a video tracker adds to the true motion.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::recording::Track;
use crate::synthetic::SimulationConfig;

/// Position jitter (white or first-order autoregressive) on the box centres and a per-track
/// error of the box size, each from its own random stream, so the traffic is the same with
/// and without noise. The box centre keeps its (jittered) place when the box size changes.
pub(super) fn add_measurement_noise(config: &SimulationConfig, tracks: &mut [Track]) {
    let rho = if config.noise_correlation_time > 0.0 {
        (-1.0 / (config.frame_rate * config.noise_correlation_time)).exp()
    } else {
        0.0
    };
    // One stationary AR(1) process of unit variance per track and axis, scaled by `std`.
    let add_ar1 = |stream: u64,
                   std: f64,
                   tracks: &mut [Track],
                   pick: fn(&mut Track) -> (&mut [f64], &mut [f64])| {
        let mut noise = ChaCha8Rng::seed_from_u64(config.seed);
        noise.set_stream(stream);
        let innovation = (1.0 - rho * rho).sqrt();
        for track in tracks.iter_mut() {
            let (xs, ys) = pick(track);
            let (mut ex, mut ey) = (0.0, 0.0);
            for i in 0..xs.len() {
                let (zx, zy): (f64, f64) =
                    (noise.sample(StandardNormal), noise.sample(StandardNormal));
                if i == 0 {
                    (ex, ey) = (zx, zy);
                } else {
                    ex = rho * ex + innovation * zx;
                    ey = rho * ey + innovation * zy;
                }
                xs[i] += std * ex;
                ys[i] += std * ey;
            }
        }
    };
    if config.noise_std > 0.0 {
        add_ar1(1, config.noise_std, tracks, |t| {
            (t.x.as_mut_slice(), t.y.as_mut_slice())
        });
    }
    if config.acceleration_noise_std > 0.0 {
        add_ar1(4, config.acceleration_noise_std, tracks, |t| {
            (
                t.x_acceleration.as_mut_slice(),
                t.y_acceleration.as_mut_slice(),
            )
        });
    }
    if config.box_noise_std > 0.0 {
        let mut noise = ChaCha8Rng::seed_from_u64(config.seed);
        noise.set_stream(3);
        for track in tracks.iter_mut() {
            let scale = |noise: &mut ChaCha8Rng| {
                let z: f64 = noise.sample(StandardNormal);
                (1.0 + config.box_noise_std * z.clamp(-3.0, 3.0)).max(0.5)
            };
            let length = track.length * scale(&mut noise);
            let width = track.width * scale(&mut noise);
            let (dx, dy) = ((track.length - length) / 2.0, (track.width - width) / 2.0);
            for i in 0..track.len() {
                track.x[i] += dx;
                track.y[i] += dy;
            }
            track.length = length;
            track.width = width;
        }
    }
}
