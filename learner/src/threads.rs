//! How many threads the SAC update uses: the flags `train`, `up` and `learner` share.

/// `--parallel-critics [WHEN]` and `--overlap-policy [WHEN]`, the same flags on `train`, `up`
/// and `learner`.
#[derive(clap::Args, Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ParallelCritics {
    /// Run the twin critics' work on two threads (in `up`, the learner's): `auto` (the
    /// default) does when the machine lets this process use two or more CPUs, `on` (also plain
    /// `--parallel-critics`) and `off` force it. The results are identical either way; only
    /// the speed differs (in a cluster the learner sets the pace, the rate limiter holding
    /// the actors to it, so a second core pays).
    #[arg(
        long = "parallel-critics",
        value_enum,
        default_value = "auto",
        num_args = 0..=1,
        default_missing_value = "on",
        value_name = "WHEN"
    )]
    #[serde(rename = "parallel_critics")]
    pub when: Toggle,
    /// With the critics on two threads, compute the policy's gradient beside the critics'
    /// gradients instead of after their step: both threads stay busy through the whole update
    /// (`maxent bench sac` times it as "overlapped"). The policy's gradient then comes from the
    /// critics before this update's step, the same parameters the losses of the critics use,
    /// so the results differ from `off`'s order. `auto` (the
    /// default) does it wherever the critics run on two threads, `on` (also plain
    /// `--overlap-policy`) too but is an error where they run on one, and `off` keeps the
    /// policy step after the critics' step.
    #[arg(
        long = "overlap-policy",
        value_enum,
        default_value = "auto",
        num_args = 0..=1,
        default_missing_value = "on",
        value_name = "WHEN"
    )]
    pub overlap_policy: Toggle,
}

impl ParallelCritics {
    /// Whether the critics run on two threads here (see [`Toggle::resolve`]).
    pub fn resolve(self) -> bool {
        self.when.resolve()
    }

    /// Whether the policy's gradient is computed beside the critics' (only ever with the
    /// critics on two threads); `--overlap-policy on` where they run on one is an error.
    pub fn overlap(self) -> std::result::Result<bool, String> {
        let parallel = self.resolve();
        if self.overlap_policy == Toggle::On && !parallel {
            return Err(format!(
                "--overlap-policy on needs the critics on two threads, and --parallel-critics {} \
                 runs them on one here",
                match self.when {
                    Toggle::Off => "off",
                    _ => "auto",
                }
            ));
        }
        Ok(parallel && self.overlap_policy != Toggle::Off)
    }
}

/// `auto`, `on` or `off` (see `--parallel-critics`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Toggle {
    /// On where this process may use two or more CPUs.
    #[default]
    Auto,
    On,
    Off,
}

impl Toggle {
    /// What `auto` resolves to here: `std::thread::available_parallelism` (which follows the
    /// CPU affinity and cgroup quota) of at least 2.
    pub fn resolve(self) -> bool {
        match self {
            Toggle::On => true,
            Toggle::Off => false,
            Toggle::Auto => std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2),
        }
    }
}
