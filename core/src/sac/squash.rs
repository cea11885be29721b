//! The tanh-squashed Gaussian policy head: sampling, the stable log-probability, and the
//! gradient of SAC's policy loss with respect to the head's outputs.
//!
//! The actor network outputs `(μ, log σ)` per action dimension. With ε ~ N(0, 1) held fixed
//! (the reparameterisation), `u = μ + σ·ε` and `a = tanh(u)`, and
//!
//! ```text
//! log π(a|s) = Σ_j [ −ε_j²/2 − log σ_j − ½·log 2π − log(1 − tanh² u_j) ]
//! log(1 − tanh² u) = 2·(log 2 − u − softplus(−2u))          (finite for every u)
//! ```
//!
//! This runs on the host: it touches only `B × dim(A)` numbers.

/// `ln(1 + e^x)` without overflow.
pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `log(1 − tanh²(u))` in the stable form.
pub fn log_one_minus_tanh_sq(u: f64) -> f64 {
    2.0 * (std::f64::consts::LN_2 - u - softplus(-2.0 * u))
}

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// The log-density contribution of one action dimension, given ε, log σ and u = μ + σ·ε.
pub fn log_prob_dim(eps: f64, log_std: f64, u: f64) -> f64 {
    -0.5 * eps * eps - log_std - HALF_LN_2PI - log_one_minus_tanh_sq(u)
}

/// A batch of reparameterised samples from the squashed Gaussian, row-major `B × A`.
#[derive(Clone, Debug, Default)]
pub struct SquashedSample {
    pub eps: Vec<f32>,
    pub std: Vec<f32>,
    /// Whether the raw log σ was inside the clamp range (else its gradient is zero).
    pub log_std_free: Vec<bool>,
    /// The squashed action tanh(u) in [−1, 1].
    pub action: Vec<f32>,
    /// `log π(a|s)` per sample (length B).
    pub log_prob: Vec<f32>,
}

/// Samples actions from head outputs `head: B × 2A` (columns `0..A` μ, `A..2A` raw log σ).
/// `eps` supplies ε (`B × A`), drawn by the caller from its own RNG.
pub fn sample(
    head: &[f32],
    act_dim: usize,
    log_std_range: (f32, f32),
    eps: Vec<f32>,
) -> SquashedSample {
    let a = act_dim;
    let b = head.len() / (2 * a);
    assert_eq!(eps.len(), b * a, "eps must be B × A");
    let mut s = SquashedSample {
        std: Vec::with_capacity(b * a),
        log_std_free: Vec::with_capacity(b * a),
        action: Vec::with_capacity(b * a),
        log_prob: Vec::with_capacity(b),
        eps,
    };
    for i in 0..b {
        let row = &head[i * 2 * a..(i + 1) * 2 * a];
        let mut lp = 0.0f64;
        for j in 0..a {
            let raw = row[a + j];
            let ls = raw.clamp(log_std_range.0, log_std_range.1) as f64;
            let std = ls.exp();
            let e = s.eps[i * a + j] as f64;
            let u = row[j] as f64 + std * e;
            lp += log_prob_dim(e, ls, u);
            s.std.push(std as f32);
            s.log_std_free
                .push(raw >= log_std_range.0 && raw <= log_std_range.1);
            s.action.push(u.tanh() as f32);
        }
        s.log_prob.push(lp as f32);
    }
    s
}

/// The deterministic action tanh(μ) for head outputs `B × 2A`.
pub fn deterministic(head: &[f32], act_dim: usize) -> Vec<f32> {
    head.chunks(2 * act_dim)
        .flat_map(|row| row[..act_dim].iter().map(|m| m.tanh()))
        .collect()
}

/// ∂L/∂(μ, raw log σ) (`B × 2A`) for the policy loss `L = mean_i(α·log π_i − Q_i)`, given
/// `dl_da = ∂L/∂a` from the critic term (already including its −1/B) and the sample.
///
/// With ε fixed: ∂ log π/∂u = 2·tanh u, ∂u/∂μ = 1, ∂u/∂log σ = σ·ε, and log π has an explicit
/// −1 per dimension in log σ; ∂a/∂u = 1 − a².
pub fn policy_loss_head_grad(
    s: &SquashedSample,
    dl_da: &[f32],
    alpha: f64,
    act_dim: usize,
) -> Vec<f32> {
    let a = act_dim;
    let b = s.log_prob.len();
    let inv_b = 1.0 / b as f64;
    let mut out = vec![0f32; b * 2 * a];
    for i in 0..b {
        for j in 0..a {
            let k = i * a + j;
            let act = s.action[k] as f64;
            let g_u = dl_da[k] as f64 * (1.0 - act * act) + alpha * inv_b * 2.0 * act;
            out[i * 2 * a + j] = g_u as f32;
            out[i * 2 * a + a + j] = if s.log_std_free[k] {
                (g_u * s.std[k] as f64 * s.eps[k] as f64 - alpha * inv_b) as f32
            } else {
                0.0
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The log-prob against the textbook form, N(u; μ, σ) − log(1 − tanh² u), where the latter is
    /// still accurate.
    #[test]
    fn log_prob_matches_hand_computation() {
        let (mu, ls, e) = (0.3f64, -0.5f64, 0.7f64);
        let std = ls.exp();
        let u = mu + std * e;
        let normal =
            -((u - mu) / std).powi(2) / 2.0 - std.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let want = normal - (1.0 - u.tanh().powi(2)).ln();
        let got = log_prob_dim(e, ls, u);
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        // A number worked out by hand: u = 0.3 + e^-0.5·0.7 = 0.724571…
        let s = sample(&[0.3, -0.5], 1, (-20.0, 2.0), vec![0.7]);
        assert!((s.log_prob[0] as f64 - want).abs() < 1e-5);
        assert!((s.action[0] as f64 - u.tanh()).abs() < 1e-6);
    }

    /// Where 1 − tanh²(u) rounds to 0 the naive form is −∞; the stable form is 2·(ln 2 − |u|).
    #[test]
    fn log_prob_is_finite_when_saturated() {
        for u in [20.0f64, -20.0, 400.0] {
            let naive = (1.0 - u.tanh().powi(2)).ln();
            assert!(naive.is_infinite());
            let stable = log_one_minus_tanh_sq(u);
            assert!(stable.is_finite());
            assert!((stable - 2.0 * (std::f64::consts::LN_2 - u.abs())).abs() < 1e-9);
        }
    }

    /// The analytic head gradient equals finite differences of the loss with a linear critic.
    #[test]
    fn head_gradient_matches_finite_differences() {
        let act_dim = 2;
        let head = vec![
            0.2f32, -0.4, -0.3, 0.1, /* row 2 */ 1.1, 0.5, -1.0, -25.0,
        ];
        let eps = vec![0.5f32, -1.2, 0.3, 0.8];
        let c = [0.7f64, -1.3]; // Q(a) = c·a, so ∂(−Q/B)/∂a = −c/B
        let alpha = 0.37;
        let loss = |h: &[f32]| -> f64 {
            let s = sample(h, act_dim, (-20.0, 2.0), eps.clone());
            let b = s.log_prob.len() as f64;
            (0..s.log_prob.len())
                .map(|i| {
                    let q: f64 = (0..act_dim)
                        .map(|j| c[j] * s.action[i * act_dim + j] as f64)
                        .sum();
                    (alpha * s.log_prob[i] as f64 - q) / b
                })
                .sum()
        };
        let s = sample(&head, act_dim, (-20.0, 2.0), eps.clone());
        let dl_da: Vec<f32> = (0..4).map(|k| (-c[k % 2] / 2.0) as f32).collect();
        let g = policy_loss_head_grad(&s, &dl_da, alpha, act_dim);
        let h = 1e-3f32;
        for k in 0..head.len() {
            let mut hp = head.clone();
            let mut hm = head.clone();
            hp[k] += h;
            hm[k] -= h;
            let fd = (loss(&hp) - loss(&hm)) / (2.0 * h as f64);
            assert!(
                (fd - g[k] as f64).abs() < 2e-3,
                "coord {k}: fd {fd} vs {}",
                g[k]
            );
        }
        // The clamped log σ (−25 < −20) gets no gradient.
        assert_eq!(g[7], 0.0);
    }
}
