//! Upper bounds on the sizes that files and messages from outside declare (weights, reward
//! networks, checkpoints, demonstrations): checked before anything is allocated from them, so
//! a crafted blob gets an error instead of aborting the process on an allocation.
//!
//! The bounds are far above any network or environment this project trains (MuJoCo's Humanoid
//! has 348 observation values; the presets' widest layer is 256) and far below what would
//! exhaust a machine's memory.

/// Observation or action values per row.
pub const MAX_DIM: usize = 1 << 16;
/// Actions of a discrete space.
pub const MAX_ACTIONS: usize = 1 << 16;
/// Layers of one network.
pub const MAX_LAYERS: usize = 64;
/// Width of one layer.
pub const MAX_WIDTH: usize = 1 << 14;
/// Scalar parameters of one network (2^27 f32: 512 MiB).
pub const MAX_PARAMS: usize = 1 << 27;

/// `value` if it is at most `max`, else a message naming `what` and both numbers.
pub fn at_most(what: &str, value: usize, max: usize) -> Result<usize, String> {
    if value > max {
        Err(format!("{what} is {value}, over the limit of {max}"))
    } else {
        Ok(value)
    }
}

/// Checks an MLP of layer sizes `sizes` (inputs, hidden…, outputs) against every bound; its
/// parameter count. The hidden widths are bounded by [`MAX_WIDTH`]; the inputs and outputs are
/// dimensions the caller has bounded already.
pub fn mlp(what: &str, sizes: &[usize]) -> Result<usize, String> {
    at_most(
        &format!("{what}: the number of layers"),
        sizes.len().saturating_sub(1),
        MAX_LAYERS,
    )?;
    for &w in sizes.iter().skip(1).take(sizes.len().saturating_sub(2)) {
        at_most(&format!("{what}: a layer width"), w, MAX_WIDTH)?;
    }
    let params = sizes
        .windows(2)
        .try_fold(0usize, |acc, w| {
            acc.checked_add(w[0].checked_mul(w[1])?.checked_add(w[1])?)
        })
        .unwrap_or(usize::MAX);
    at_most(&format!("{what}: the parameter count"), params, MAX_PARAMS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_over_the_limits_are_named() {
        assert!(at_most("obs_dim", 17, MAX_DIM).is_ok());
        let e = at_most("obs_dim", usize::MAX, MAX_DIM).unwrap_err();
        assert!(e.contains("obs_dim") && e.contains("over the limit"), "{e}");
        assert_eq!(
            mlp("policy", &[17, 256, 256, 12]).unwrap(),
            17 * 256 + 256 + 256 * 256 + 256 + 256 * 12 + 12
        );
        assert!(mlp("policy", &[17; 100]).unwrap_err().contains("layers"));
        assert!(mlp("policy", &[17, 1 << 20, 1])
            .unwrap_err()
            .contains("width"));
        assert!(mlp("policy", &[1 << 14, 1 << 14, 1 << 14])
            .unwrap_err()
            .contains("parameter count"));
    }
}
