//! The stateful sensor noise: bias instability as a bank of Gauss–Markov processes and the
//! random walks, advanced block by block.

use super::*;

/// Allan variance of a first-order Gauss–Markov process of variance `var` and correlation time
/// `tc` at averaging time `tau`: `var·(tc/τ)²·(2x − 3 + 4e^{−x} − e^{−2x})`, `x = τ/tc`.
pub fn gauss_markov_allan_var(var: f64, tc_s: f64, tau_s: f64) -> f64 {
    let x = tau_s / tc_s;
    if x < 1e-4 {
        // The bracket is (2/3)x³ − x⁴/2 + …: use the series to avoid cancellation. (For
        // τ ≪ tc the process looks like a random walk with K² = 2·var/tc: K²τ/3 = var·x·2/3.)
        return var * x * (2.0 / 3.0 - x / 2.0);
    }
    var / (x * x) * (2.0 * x - 3.0 + 4.0 * (-x).exp() - (-2.0 * x).exp())
}

/// Correlation times of the bias-instability bank: two per decade from `tau_min` to `tau_max`.
pub(super) fn bank_taus(tau_min_s: f64, tau_max_s: f64) -> Vec<f64> {
    let decades = (tau_max_s / tau_min_s).log10();
    let n = (2.0 * decades).ceil().max(0.0) as usize + 1;
    (0..n)
        .map(|k| {
            if n == 1 {
                tau_min_s
            } else {
                tau_min_s * (tau_max_s / tau_min_s).powf(k as f64 / (n - 1) as f64)
            }
        })
        .collect()
}

/// The variance each bank member needs so that the bank's Allan deviation averages
/// `0.664·B` over the middle of its range (log-spaced τ between 3·τ_min and τ_max/3, or the
/// geometric centre when the range is narrow).
pub(super) fn bank_member_var(taus: &[f64], b_mps2: f64) -> f64 {
    let (lo, hi) = (taus[0], taus[taus.len() - 1]);
    let (a, z) = if hi / lo > 9.0 {
        (3.0 * lo, hi / 3.0)
    } else {
        let c = (lo * hi).sqrt() * 1.9;
        (c, c)
    };
    let m = 16;
    let mut mean = 0.0;
    for j in 0..m {
        let tau = a * (z / a).powf(j as f64 / (m - 1) as f64);
        mean += taus
            .iter()
            .map(|&tc| gauss_markov_allan_var(1.0, tc, tau))
            .sum::<f64>();
    }
    mean /= m as f64;
    (BIAS_INSTABILITY_FLOOR * b_mps2).powi(2) / mean
}

/// Random walk plus a Gauss–Markov bank per accelerometer channel, advanced block by block.
#[derive(Debug, Clone)]
pub(super) struct DriftNoise {
    rng: ChaCha8Rng,
    /// Random-walk increment per block, `K·√(M·T)`, m/s².
    arw_step_mps2: f64,
    /// Per bank member: `exp(−M·T/τ)`, stationary σ, drive σ·√(1 − a²).
    gm: Vec<(f64, f64, f64)>,
    /// Random walk state at block `block + 1`, per channel.
    rw_mps2: [f64; 6],
    /// Bank states at block `block + 1`: `gm_state[member][channel]`.
    gm_state: Vec<[f64; 6]>,
    /// Total at the start of block `block` and of block `block + 1`.
    start_mps2: [f64; 6],
    end_mps2: [f64; 6],
    block: u64,
}

impl DriftNoise {
    pub(super) fn new(cfg: &NoiseConfig, period_s: f64, seed: [u8; 32], stream: u64) -> Self {
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(stream);
        let block_s = DRIFT_BLOCK_SAMPLES as f64 * period_s;
        let gm: Vec<(f64, f64, f64)> = if cfg.bias_instability_mps2 > 0.0 {
            let taus = bank_taus(
                cfg.bias_instability_tau_min_s,
                cfg.bias_instability_tau_max_s,
            );
            let var = bank_member_var(&taus, cfg.bias_instability_mps2);
            taus.iter()
                .map(|tc| {
                    let a = (-block_s / tc).exp();
                    let sd = var.sqrt();
                    (a, sd, sd * (1.0 - a * a).max(0.0).sqrt())
                })
                .collect()
        } else {
            Vec::new()
        };
        // The bank starts in its stationary distribution (the sensor has been powered long
        // enough for its flicker to be what it always is); the random walk starts at 0 (its
        // turn-on value is the configured bias).
        let gm_state: Vec<[f64; 6]> = gm
            .iter()
            .map(|&(_, sd, _)| std::array::from_fn(|_| sd * rng.sample::<f64, _>(StandardNormal)))
            .collect();
        let mut n = Self {
            rng,
            arw_step_mps2: cfg.arw_mps2_per_sqrt_s * block_s.sqrt(),
            gm,
            rw_mps2: [0.0; 6],
            gm_state,
            start_mps2: [0.0; 6],
            end_mps2: [0.0; 6],
            block: 0,
        };
        n.start_mps2 = n.total();
        n.step_states(1);
        n.end_mps2 = n.total();
        n
    }

    pub(super) fn total(&self) -> [f64; 6] {
        std::array::from_fn(|c| self.rw_mps2[c] + self.gm_state.iter().map(|s| s[c]).sum::<f64>())
    }

    /// Advance the states by `n` blocks: block by block for `n == 1`, else the exact `n`-block
    /// Gaussian transition (same distribution, one draw per state).
    pub(super) fn step_states(&mut self, n: u64) {
        let nf = n as f64;
        for c in 0..6 {
            let w: f64 = self.rng.sample(StandardNormal);
            self.rw_mps2[c] += self.arw_step_mps2 * nf.sqrt() * w;
            for (k, &(a, sd, drive)) in self.gm.iter().enumerate() {
                let w: f64 = self.rng.sample(StandardNormal);
                let s = &mut self.gm_state[k][c];
                if n == 1 {
                    *s = a * *s + drive * w;
                } else {
                    let an = a.powf(nf);
                    *s = an * *s + sd * (1.0 - an * an).max(0.0).sqrt() * w;
                }
            }
        }
    }

    pub(super) fn advance_to_block(&mut self, b: u64) {
        if b <= self.block {
            return;
        }
        let gap = b - self.block;
        if gap > MAX_STEPPED_BLOCKS {
            // States are at block+1; bring them to b, then one more block for `end`.
            if gap > 1 {
                self.step_states(gap - 1);
            }
            self.block = b;
            self.start_mps2 = self.total();
            self.step_states(1);
            self.end_mps2 = self.total();
            return;
        }
        while self.block < b {
            self.block += 1;
            self.start_mps2 = self.end_mps2;
            self.step_states(1);
            self.end_mps2 = self.total();
        }
    }

    /// Value at `seq` (whose block must be the current one; an earlier seq gets the current
    /// block's start, the state cannot rewind).
    pub(super) fn value_mps2(&self, seq: u64) -> [f64; 6] {
        let b = seq / DRIFT_BLOCK_SAMPLES;
        if b != self.block {
            return self.start_mps2;
        }
        let frac = (seq % DRIFT_BLOCK_SAMPLES) as f64 / DRIFT_BLOCK_SAMPLES as f64;
        std::array::from_fn(|c| self.start_mps2[c] + (self.end_mps2[c] - self.start_mps2[c]) * frac)
    }
}
