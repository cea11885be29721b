//! Temporally correlated ("colored") Gaussian action noise: sequences whose power spectrum
//! falls as 1/f^β — β = 0 white (independent draws, SAC's own), β = 1 pink, β = 2 red
//! (Brownian-like). Eberhard et al., "Pink Noise Is All You Need" (ICLR 2023), replace the
//! white ε of a Gaussian policy's sample u = μ + σ·ε by pink ε: each draw is still N(0, 1)
//! marginally, so σ keeps its meaning, but consecutive draws are correlated, and a policy
//! pushes the same way long enough to get somewhere (MountainCar's hill) instead of
//! dithering in place.
//!
//! **How a sequence is made.** Per stream (one env's action dimension) a chunk of `len`
//! values (a power of two) is drawn at once in the frequency domain: for k = 1 … len/2 the
//! coefficient X_k = s_k·(a_k + i·b_k) with a, b ~ N(0, 1) and s_k = (k/len)^(−β/2); the DC
//! and Nyquist coefficients are real with √2 the weight (s_0 = s_1: the lowest frequency a chunk
//! can hold stands in for the ones below it); X_{len−k} = conj(X_k), so the inverse FFT is
//! real. The chunk is divided by its exact standard deviation,
//! sqrt(4/len² · (Σ_{0<k<len/2} s_k² + (s_0² + s_{len/2}²)/2)), so every value is N(0, 1).
//! A stream's next episode starts a fresh chunk ([`ColoredNoise::reset`]); one that runs past
//! `len` steps continues with a fresh chunk too.
//!
//! The FFT is a plain iterative radix-2 Cooley–Tukey transform, tested against the O(n²)
//! sum.

use crate::rng::Rng;

/// The chunk length used when none is given: at least the episode length of the classic and
/// MuJoCo tasks (1000 steps).
pub const DEFAULT_LEN: usize = 1024;

/// The longest chunk accepted (2²⁰ values per stream).
pub const MAX_LEN: usize = 1 << 20;

/// In-place complex FFT of `re` + i·`im` (lengths equal, a power of two):
/// X_k = Σ_t x_t·e^(−2πi·k·t/n), or with `inverse` the unnormalised e^(+2πi·k·t/n) sum.
pub fn fft(re: &mut [f64], im: &mut [f64], inverse: bool) {
    let n = re.len();
    assert_eq!(
        n,
        im.len(),
        "fft: real and imaginary parts differ in length"
    );
    assert!(n.is_power_of_two(), "fft: length {n} is not a power of two");
    // Bit-reversal permutation.
    let bits = n.trailing_zeros();
    for i in 0..n {
        let j = if bits == 0 {
            0
        } else {
            i.reverse_bits() >> (usize::BITS - bits)
        };
        if i < j {
            re.swap(i, j);
            im.swap(i, j);
        }
    }
    let sign = if inverse { 1.0 } else { -1.0 };
    let mut size = 2;
    while size <= n {
        let half = size / 2;
        let step = sign * 2.0 * std::f64::consts::PI / size as f64;
        for start in (0..n).step_by(size) {
            for k in 0..half {
                let (s, c) = (step * k as f64).sin_cos();
                let (a, b) = (start + k, start + k + half);
                let tr = re[b] * c - im[b] * s;
                let ti = re[b] * s + im[b] * c;
                re[b] = re[a] - tr;
                im[b] = im[a] - ti;
                re[a] += tr;
                im[a] += ti;
            }
        }
        size *= 2;
    }
}

/// Why colored noise could not be set up.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("colored noise: {0}")]
pub struct ColoredNoiseError(pub String);

/// Checks an exponent and a chunk length: β finite in [0, 4], `len` a power of two in
/// 4 ..= [`MAX_LEN`].
pub fn check(beta: f64, len: usize) -> Result<(), ColoredNoiseError> {
    if !(beta.is_finite() && (0.0..=4.0).contains(&beta)) {
        return Err(ColoredNoiseError(format!(
            "beta = {beta} must be in [0, 4] (0 white, 1 pink, 2 red)"
        )));
    }
    if !(len.is_power_of_two() && (4..=MAX_LEN).contains(&len)) {
        return Err(ColoredNoiseError(format!(
            "len = {len} must be a power of two from 4 to {MAX_LEN}"
        )));
    }
    Ok(())
}

/// One chunk of `len` N(0, 1) values with spectrum 1/f^β (see the module documentation).
pub fn chunk(beta: f64, len: usize, rng: &mut Rng) -> Vec<f64> {
    let half = len / 2;
    let s = |k: usize| (k.max(1) as f64 / len as f64).powf(-beta / 2.0);
    let mut re = vec![0.0; len];
    let mut im = vec![0.0; len];
    let root2 = std::f64::consts::SQRT_2;
    re[0] = s(0) * root2 * rng.normal();
    for k in 1..half {
        let (a, b) = (rng.normal(), rng.normal());
        re[k] = s(k) * a;
        im[k] = s(k) * b;
        re[len - k] = re[k];
        im[len - k] = -im[k];
    }
    re[half] = s(half) * root2 * rng.normal();
    fft(&mut re, &mut im, true);
    let pairs: f64 = (1..half).map(|k| s(k) * s(k)).sum();
    let var = 4.0 / (len * len) as f64 * (pairs + (s(0) * s(0) + s(half) * s(half)) / 2.0);
    let norm = 1.0 / (len as f64 * var.sqrt());
    re.iter().map(|v| v * norm).collect()
}

/// Colored noise for `streams` independent streams of `dims` values each (one stream per env,
/// one value per action dimension per step); see the module documentation.
#[derive(Clone, Debug)]
pub struct ColoredNoise {
    beta: f64,
    len: usize,
    dims: usize,
    rng: Rng,
    /// Per stream: its chunk, time-major (`len × dims`), and the next step in it.
    chunks: Vec<(Vec<f32>, usize)>,
}

impl ColoredNoise {
    /// Noise of exponent `beta` in chunks of `len` steps, drawing from `rng` (its own stream:
    /// fork it off the caller's).
    pub fn new(
        beta: f64,
        len: usize,
        streams: usize,
        dims: usize,
        rng: Rng,
    ) -> Result<Self, ColoredNoiseError> {
        check(beta, len)?;
        if streams == 0 || dims == 0 {
            return Err(ColoredNoiseError(format!(
                "needs at least one stream and one dimension ({streams} × {dims})"
            )));
        }
        Ok(Self {
            beta,
            len,
            dims,
            rng,
            chunks: vec![(Vec::new(), 0); streams],
        })
    }

    /// The exponent β.
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// The number of streams.
    pub fn streams(&self) -> usize {
        self.chunks.len()
    }

    /// The values per step of a stream.
    pub fn dims(&self) -> usize {
        self.dims
    }

    /// Stream `stream`'s next step (`dims` values, each N(0, 1)); a new chunk is drawn when
    /// the stream has none left.
    pub fn next(&mut self, stream: usize) -> &[f32] {
        let (len, dims) = (self.len, self.dims);
        let (buf, pos) = &mut self.chunks[stream];
        if *pos * dims >= buf.len() {
            let per_dim: Vec<Vec<f64>> = (0..dims)
                .map(|_| chunk(self.beta, len, &mut self.rng))
                .collect();
            *buf = (0..len)
                .flat_map(|t| per_dim.iter().map(move |d| d[t] as f32))
                .collect();
            *pos = 0;
        }
        let at = *pos * dims;
        *pos += 1;
        &buf[at..at + dims]
    }

    /// Every stream's next step, stream after stream (`streams × dims` values).
    pub fn sample(&mut self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.chunks.len() * self.dims);
        for i in 0..self.chunks.len() {
            out.extend_from_slice(self.next(i));
        }
        out
    }

    /// Stream `stream` starts a fresh sequence at its next step (a new episode).
    pub fn reset(&mut self, stream: usize) {
        self.chunks[stream] = (Vec::new(), 0);
    }

    /// Every stream starts a fresh sequence.
    pub fn reset_all(&mut self) {
        for c in &mut self.chunks {
            *c = (Vec::new(), 0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fft_matches_the_direct_sum_and_inverts() {
        let mut rng = Rng::seed(3);
        for n in [1usize, 2, 8, 64] {
            let x: Vec<(f64, f64)> = (0..n).map(|_| (rng.normal(), rng.normal())).collect();
            let (mut re, mut im): (Vec<f64>, Vec<f64>) = x.iter().copied().unzip();
            fft(&mut re, &mut im, false);
            for k in 0..n {
                let (mut sr, mut si) = (0.0, 0.0);
                for (t, &(a, b)) in x.iter().enumerate() {
                    let th = -2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64;
                    sr += a * th.cos() - b * th.sin();
                    si += a * th.sin() + b * th.cos();
                }
                assert!(
                    (re[k] - sr).abs() < 1e-9 && (im[k] - si).abs() < 1e-9,
                    "n {n} k {k}"
                );
            }
            fft(&mut re, &mut im, true);
            for (t, &(a, b)) in x.iter().enumerate() {
                assert!((re[t] / n as f64 - a).abs() < 1e-12);
                assert!((im[t] / n as f64 - b).abs() < 1e-12);
            }
        }
    }

    fn values(beta: f64, chunks: usize, len: usize) -> Vec<Vec<f64>> {
        let mut rng = Rng::seed(7);
        (0..chunks).map(|_| chunk(beta, len, &mut rng)).collect()
    }

    fn lag1(cs: &[Vec<f64>]) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for c in cs {
            num += c.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
            den += c[..c.len() - 1].iter().map(|v| v * v).sum::<f64>();
        }
        num / den
    }

    #[test]
    fn every_value_is_standard_normal_whatever_the_color() {
        for beta in [0.0, 1.0, 2.0] {
            let cs = values(beta, 400, 256);
            // The variance at a fixed time step, across chunks (pink and red chunks each wander
            // as a whole, so pooling within a chunk would not show the marginal).
            for t in [0usize, 100, 255] {
                let col: Vec<f64> = cs.iter().map(|c| c[t]).collect();
                let mean = col.iter().sum::<f64>() / col.len() as f64;
                let var = col.iter().map(|v| v * v).sum::<f64>() / col.len() as f64;
                assert!(mean.abs() < 0.2, "beta {beta} t {t}: mean {mean}");
                assert!((var - 1.0).abs() < 0.2, "beta {beta} t {t}: variance {var}");
            }
            let all: Vec<f64> = cs.iter().flatten().copied().collect();
            let var = all.iter().map(|v| v * v).sum::<f64>() / all.len() as f64;
            assert!(
                (var - 1.0).abs() < 0.05,
                "beta {beta}: pooled second moment {var}"
            );
        }
    }

    #[test]
    fn correlation_grows_with_the_exponent() {
        let white = lag1(&values(0.0, 100, 1024));
        let pink = lag1(&values(1.0, 100, 1024));
        let red = lag1(&values(2.0, 100, 1024));
        assert!(white.abs() < 0.02, "white lag-1 correlation {white}");
        assert!(pink > 0.5 && pink < 0.95, "pink lag-1 correlation {pink}");
        assert!(red > 0.95, "red lag-1 correlation {red}");
    }

    #[test]
    fn the_spectrum_falls_as_one_over_f_to_the_beta() {
        let len = 512;
        for beta in [0.0, 1.0, 2.0] {
            // The mean periodogram over chunks, then the least-squares slope of log power on
            // log frequency over 1 ≤ k < len/2.
            let mut power = vec![0.0; len / 2];
            for c in values(beta, 200, len) {
                let mut re = c.clone();
                let mut im = vec![0.0; len];
                fft(&mut re, &mut im, false);
                for k in 1..len / 2 {
                    power[k] += re[k] * re[k] + im[k] * im[k];
                }
            }
            let pts: Vec<(f64, f64)> = (1..len / 2)
                .map(|k| ((k as f64).ln(), power[k].ln()))
                .collect();
            let n = pts.len() as f64;
            let (mx, my) = (
                pts.iter().map(|p| p.0).sum::<f64>() / n,
                pts.iter().map(|p| p.1).sum::<f64>() / n,
            );
            let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
                / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
            assert!((slope + beta).abs() < 0.05, "beta {beta}: slope {slope}");
        }
    }

    #[test]
    fn streams_are_independent_and_reset_starts_a_new_sequence() {
        let mut n = ColoredNoise::new(1.0, 64, 2, 3, Rng::seed(1)).unwrap();
        let first: Vec<f32> = n.next(0).to_vec();
        assert_eq!(first.len(), 3);
        let other: Vec<f32> = n.next(1).to_vec();
        assert_ne!(first, other);
        // Same seed, same draws: the sequence is a function of the rng alone.
        let mut m = ColoredNoise::new(1.0, 64, 2, 3, Rng::seed(1)).unwrap();
        assert_eq!(m.next(0), &first[..]);
        let s = n.sample();
        assert_eq!(s.len(), 6);
        // 64 steps per chunk: the 65th step of a stream comes from a fresh chunk, as does the
        // step after a reset.
        for _ in 0..70 {
            n.next(0);
        }
        n.reset(1);
        assert!(n.chunks[1].0.is_empty());
        n.next(1);
        assert_eq!(n.chunks[1].1, 1);
        assert_eq!(n.chunks[0].1, 72 - 64);
    }

    #[test]
    fn bad_settings_are_refused_with_the_reason() {
        let e = ColoredNoise::new(1.0, 1000, 1, 1, Rng::seed(0)).unwrap_err();
        assert!(e.to_string().contains("power of two"), "{e}");
        let e = ColoredNoise::new(-1.0, 1024, 1, 1, Rng::seed(0)).unwrap_err();
        assert!(e.to_string().contains("beta = -1"), "{e}");
        assert!(ColoredNoise::new(f64::NAN, 1024, 1, 1, Rng::seed(0)).is_err());
        assert!(ColoredNoise::new(1.0, 1024, 0, 1, Rng::seed(0)).is_err());
    }
}
