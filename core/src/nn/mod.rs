//! Multilayer perceptrons with hand-written backward passes on candle-core matmuls, and Adam.
//!
//! For the small networks of SAC (256-256) candle's autograd spends several times the forward
//! pass in backward; [`Mlp::backward`] computes the same gradients directly (checked against
//! autograd in the tests), so an update is a fixed sequence of matmuls. Weights are stored as
//! `(in, out)` so a layer is `x·W + b`; checkpoints store them transposed, in PyTorch's layout.

mod adam;
mod ops;

pub use adam::{Adam, AdamConfig, ScalarAdam};
pub use ops::polyak_update;

use crate::rng::Rng;
use candle_core::{DType, Device, Result, Tensor};

/// One affine layer `x·W + b` with `W: (in, out)`, `b: (out,)`.
#[derive(Debug)]
pub struct Linear {
    pub w: Tensor,
    pub b: Tensor,
}

impl Linear {
    /// PyTorch's default init: W and b uniform in ±1/sqrt(in), drawn from our own RNG.
    pub fn new(inp: usize, out: usize, rng: &mut Rng, device: &Device) -> Result<Self> {
        let bound = 1.0 / (inp as f64).sqrt();
        let w: Vec<f32> = (0..inp * out)
            .map(|_| rng.uniform_in(-bound, bound) as f32)
            .collect();
        let b: Vec<f32> = (0..out)
            .map(|_| rng.uniform_in(-bound, bound) as f32)
            .collect();
        Ok(Self {
            w: Tensor::from_vec(w, (inp, out), device)?,
            b: Tensor::from_vec(b, out, device)?,
        })
    }

    pub fn in_dim(&self) -> usize {
        self.w.dims()[0]
    }

    pub fn out_dim(&self) -> usize {
        self.w.dims()[1]
    }

    /// `x·W + b`, then ReLU when `relu`.
    fn forward(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        ops::bias_act(&x.matmul(&self.w)?, &self.b, relu)
    }

    /// A deep copy (fresh storage), e.g. for a target network.
    pub fn deep_clone(&self) -> Result<Self> {
        Ok(Self {
            w: self.w.copy()?,
            b: self.b.copy()?,
        })
    }
}

/// A ReLU MLP: hidden layers with ReLU, a linear output layer.
#[derive(Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

/// What [`Mlp::forward_cached`] keeps for the backward pass: the input of every layer.
#[derive(Debug)]
pub struct MlpCache {
    inputs: Vec<Tensor>,
}

/// Gradients of one [`Linear`].
#[derive(Debug)]
pub struct LinearGrad {
    pub w: Tensor,
    pub b: Tensor,
}

impl Mlp {
    /// An MLP `sizes[0] → sizes[1] → … → sizes[last]`.
    pub fn new(sizes: &[usize], rng: &mut Rng, device: &Device) -> Result<Self> {
        assert!(sizes.len() >= 2, "an MLP needs an input and an output size");
        let layers = sizes
            .windows(2)
            .map(|w| Linear::new(w[0], w[1], rng, device))
            .collect::<Result<_>>()?;
        Ok(Self { layers })
    }

    pub fn in_dim(&self) -> usize {
        self.layers[0].in_dim()
    }

    pub fn out_dim(&self) -> usize {
        self.layers.last().expect("non-empty").out_dim()
    }

    /// Every parameter tensor, in order (w0, b0, w1, b1, …).
    pub fn params(&self) -> Vec<&Tensor> {
        self.layers.iter().flat_map(|l| [&l.w, &l.b]).collect()
    }

    /// Every parameter tensor, mutably, in the order of [`Mlp::params`].
    pub fn params_mut(&mut self) -> Vec<&mut Tensor> {
        self.layers
            .iter_mut()
            .flat_map(|l| [&mut l.w, &mut l.b])
            .collect()
    }

    /// The number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.in_dim() * l.out_dim() + l.out_dim())
            .sum()
    }

    /// A deep copy with its own storage.
    pub fn deep_clone(&self) -> Result<Self> {
        Ok(Self {
            layers: self
                .layers
                .iter()
                .map(Linear::deep_clone)
                .collect::<Result<_>>()?,
        })
    }

    /// The output for a batch `x: (B, in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h, i < last)?;
        }
        Ok(h)
    }

    /// The output, keeping what [`Mlp::backward`] needs.
    pub fn forward_cached(&self, x: &Tensor) -> Result<(Tensor, MlpCache)> {
        let mut inputs = Vec::with_capacity(self.layers.len());
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            inputs.push(h.clone());
            h = l.forward(&h, i < last)?;
        }
        Ok((h, MlpCache { inputs }))
    }

    /// Backpropagates `dout = ∂L/∂output (B, out)`.
    ///
    /// Returns the parameter gradients (when `param_grads`) in the order of [`Mlp::params`], and
    /// `∂L/∂x` (when `input_grad`). Skipping what is not needed skips its matmuls: the actor
    /// loss needs only the critics' input gradient.
    pub fn backward(
        &self,
        cache: &MlpCache,
        dout: &Tensor,
        param_grads: bool,
        input_grad: bool,
    ) -> Result<(Vec<LinearGrad>, Option<Tensor>)> {
        let n = self.layers.len();
        let mut grads = Vec::with_capacity(if param_grads { n } else { 0 });
        let mut dz = dout.clone();
        let batch = dout.dims()[0];
        let ones = Tensor::ones((1, batch), DType::F32, dout.device())?;
        let mut dx = None;
        for i in (0..n).rev() {
            let a = &cache.inputs[i];
            let layer = &self.layers[i];
            if param_grads {
                let gw = ops::transpose(a)?.matmul(&dz)?;
                // Column sums as a (1,B)·(B,out) matmul: one fast kernel on every device.
                let gb = ones.matmul(&dz)?.squeeze(0)?;
                grads.push(LinearGrad { w: gw, b: gb });
            }
            if i > 0 || input_grad {
                let da = dz.matmul(&ops::transpose(&layer.w)?)?;
                if i > 0 {
                    // a = relu(z): the ReLU passes gradient where its output is positive.
                    dz = ops::relu_backward(&da, a)?;
                } else {
                    dx = Some(da);
                }
            }
        }
        grads.reverse();
        Ok((grads, dx))
    }
}

/// Flattens [`LinearGrad`]s into the order of [`Mlp::params`].
pub fn flatten_grads(grads: Vec<LinearGrad>) -> Vec<Tensor> {
    grads.into_iter().flat_map(|g| [g.w, g.b]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// The hand-written backward pass equals candle's autograd to 1e-5.
    #[test]
    fn backward_matches_autograd() {
        let dev = Device::Cpu;
        let mut rng = Rng::seed(11);
        let mlp = Mlp::new(&[5, 32, 16, 3], &mut rng, &dev).unwrap();
        let b = 8;
        let x = Tensor::from_vec(rng.normal_vec_f32(b * 5), (b, 5), &dev).unwrap();
        let r = Tensor::from_vec(rng.normal_vec_f32(b * 3), (b, 3), &dev).unwrap();

        // Autograd: the same network built from Vars; loss = Σ out ⊙ r.
        let vars: Vec<Var> = mlp
            .params()
            .iter()
            .map(|p| Var::from_tensor(p).unwrap())
            .collect();
        let xv = Var::from_tensor(&x).unwrap();
        let mut h = xv.as_tensor().clone();
        for i in 0..3 {
            h = h
                .matmul(vars[2 * i].as_tensor())
                .unwrap()
                .broadcast_add(vars[2 * i + 1].as_tensor())
                .unwrap();
            if i < 2 {
                h = h.relu().unwrap();
            }
        }
        let loss = (&h * &r).unwrap().sum_all().unwrap();
        let store = loss.backward().unwrap();

        let (out, cache) = mlp.forward_cached(&x).unwrap();
        assert!(max_abs_diff(&out, &h) < 1e-6);
        let (grads, dx) = mlp.backward(&cache, &r, true, true).unwrap();
        let grads = flatten_grads(grads);
        for (g, v) in grads.iter().zip(&vars) {
            let want = store.get(v.as_tensor()).unwrap();
            assert_eq!(g.dims(), want.dims());
            let d = max_abs_diff(g, want);
            assert!(d < 1e-5, "param grad differs by {d}");
        }
        let want_dx = store.get(xv.as_tensor()).unwrap();
        assert!(max_abs_diff(dx.as_ref().unwrap(), want_dx) < 1e-5);

        // Input gradient alone is the same as with parameter gradients.
        let (none, dx2) = mlp.backward(&cache, &r, false, true).unwrap();
        assert!(none.is_empty());
        assert!(max_abs_diff(dx.as_ref().unwrap(), dx2.as_ref().unwrap()) < 1e-7);
    }

    #[test]
    fn init_is_pytorch_like() {
        let mut rng = Rng::seed(0);
        let l = Linear::new(256, 256, &mut rng, &Device::Cpu).unwrap();
        let w = l.w.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let bound = 1.0 / 16.0;
        assert!(w.iter().all(|v| v.abs() <= bound));
        let var = w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32;
        // Uniform(±b) has variance b²/3.
        assert!((var - bound * bound / 3.0).abs() < 1e-4, "{var}");
    }
}
