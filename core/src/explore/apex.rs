//! The Ape-X per-actor ε (Horgan et al. 2018): actor i of N explores with a fixed
//! εᵢ = ε^(1 + α·i/(N−1)), so the fleet spans ε (actor 0) down to ε^(1+α) (actor N−1).

/// The Ape-X base ε.
pub const APEX_EPSILON: f64 = 0.4;
/// The Ape-X exponent spread α.
pub const APEX_ALPHA: f64 = 7.0;

/// εᵢ = ε^(1 + α·i/(N−1)) for actor `i` of `n_actors`. A single actor (N = 1) gets ε itself
/// (the exponent's i/(N−1) is taken as 0 rather than 0/0).
pub fn apex_epsilon(i: usize, n_actors: usize, epsilon: f64, alpha: f64) -> f64 {
    assert!(
        i < n_actors,
        "actor index {i} out of range for {n_actors} actors"
    );
    let frac = if n_actors > 1 {
        i as f64 / (n_actors - 1) as f64
    } else {
        0.0
    };
    epsilon.powf(1.0 + alpha * frac)
}

/// The ε of every actor, [`apex_epsilon`] for i = 0..N.
pub fn apex_epsilons(n_actors: usize, epsilon: f64, alpha: f64) -> Vec<f64> {
    (0..n_actors)
        .map(|i| apex_epsilon(i, n_actors, epsilon, alpha))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_monotone() {
        let e = apex_epsilons(16, APEX_EPSILON, APEX_ALPHA);
        assert!((e[0] - 0.4).abs() < 1e-15);
        assert!((e[15] - 0.4f64.powi(8)).abs() < 1e-15);
        assert!(e.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn single_actor_is_finite() {
        let e = apex_epsilons(1, APEX_EPSILON, APEX_ALPHA);
        assert_eq!(e, vec![0.4]);
        assert!(apex_epsilons(0, 0.4, 7.0).is_empty());
    }
}
