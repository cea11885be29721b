//! [`Arm`]: one exploration setting of an actor, a pair (ε, scale): with probability ε an env
//! gets a uniformly random action from the action space (for a box a uniform point of the
//! box, for discrete actions a uniform index), otherwise the policy's action sampled with its
//! noise scaled by `scale` ([`Sac::act_scaled`]: the Gaussian σ × scale for a box, the
//! softmax temperature for discrete actions; 1 is SAC's own sampling, 0 the deterministic
//! action). Its text form is `eps<ε>`, `scale<s>` or `eps<ε>+scale<s>`.
//!
//! [`Sac::act_scaled`]: crate::sac::Sac::act_scaled

use std::fmt;
use std::str::FromStr;

/// One exploration setting: with probability `epsilon` a uniformly random action, otherwise
/// the policy's action sampled with its noise multiplied by `scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arm {
    /// Probability of a uniformly random action, in [0, 1].
    pub epsilon: f64,
    /// Noise scale of the policy's sample (σ multiplier or softmax temperature), ≥ 0.
    pub scale: f64,
}

impl Arm {
    /// SAC's own sampling: ε = 0, scale 1.
    pub const POLICY: Arm = Arm {
        epsilon: 0.0,
        scale: 1.0,
    };

    /// Checks that ε is a probability and the scale finite and ≥ 0.
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(format!(
                "eps = {} is not a probability in [0, 1]",
                self.epsilon
            ));
        }
        check_scale(self.scale)
    }
}

/// Checks a noise scale: finite and ≥ 0.
pub fn check_scale(scale: f64) -> Result<(), String> {
    if scale.is_finite() && scale >= 0.0 {
        Ok(())
    } else {
        Err(format!("scale = {scale} must be finite and >= 0"))
    }
}

impl fmt::Display for Arm {
    /// `eps0.1`, `scale2` or `eps0.1+scale0` (the form [`FromStr`] parses).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.epsilon == 0.0, self.scale == 1.0) {
            (true, _) => write!(f, "scale{}", self.scale),
            (false, true) => write!(f, "eps{}", self.epsilon),
            (false, false) => write!(f, "eps{}+scale{}", self.epsilon, self.scale),
        }
    }
}

impl FromStr for Arm {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let text = text.trim();
        if text.is_empty() {
            return Err("an empty arm (arms are eps<ε>, scale<s> or eps<ε>+scale<s>)".into());
        }
        let (mut epsilon, mut scale) = (None, None);
        for part in text.split('+').map(str::trim) {
            let (slot, value) = if let Some(v) = part.strip_prefix("eps") {
                (&mut epsilon, v)
            } else if let Some(v) = part.strip_prefix("scale") {
                (&mut scale, v)
            } else {
                return Err(format!(
                    "arm {text:?}: {part:?} is neither eps<ε> nor scale<s>"
                ));
            };
            if slot.is_some() {
                return Err(format!("arm {text:?} sets {part:?} twice"));
            }
            *slot = Some(
                value
                    .parse::<f64>()
                    .map_err(|_| format!("arm {text:?}: {value:?} is not a number"))?,
            );
        }
        let arm = Arm {
            epsilon: epsilon.unwrap_or(0.0),
            scale: scale.unwrap_or(1.0),
        };
        arm.validate().map_err(|e| format!("arm {text:?}: {e}"))?;
        Ok(arm)
    }
}
