//! Multilayer perceptrons with hand-written backward passes on candle-core matmuls, and Adam.
//!
//! One MLP type for every network of the crate: SAC's actor and critics (ReLU, f32, the
//! defaults), the AIRL reward network (tanh, f32, [`crate::irl::adversarial`]) and the tabular
//! IRL's MLP reward (tanh, f64, [`crate::irl::reward`]); and one [`Adam`] (optionally AdamW)
//! for all of them (the tabular learner defaults to L-BFGS). For the small networks of SAC
//! (256-256) candle's autograd spends several times the forward pass in backward;
//! [`Mlp::backward`] computes the same gradients directly (checked against autograd in the
//! tests, for both activations), so an update is a fixed sequence of matmuls. Weights are
//! stored as `(in, out)` so a layer is `x·W + b`; checkpoints store them transposed, in
//! PyTorch's layout ([`Linear::from_torch`], [`Linear::torch_weight`]).
//!
//! The elementwise work (a layer's bias and activation, the activation's backward, Adam) runs
//! as fused kernels on f32 CPU tensors (`ops.rs`) and as ordinary tensor ops otherwise.

mod adam;
mod ops;

pub use adam::{Adam, AdamConfig, ScalarAdam};
pub use ops::{matmul, polyak_update};

use crate::rng::Rng;
use candle_core::{bail, DType, Device, Result, Tensor};

/// The nonlinearity after every hidden layer of an [`Mlp`] (the output layer is linear).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Activation {
    /// `max(0, x)`: SAC's networks.
    #[default]
    Relu,
    /// `tanh(x)`: the IRL reward networks (smooth, bounded features).
    Tanh,
}

/// How a [`Linear`] layer's parameters are drawn (always from our own RNG).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Init {
    /// PyTorch's `nn.Linear` default: W and b uniform in ±1/sqrt(in); W drawn in `(in, out)`
    /// order, then b.
    #[default]
    Torch,
    /// Glorot (Xavier) uniform: W uniform in ±sqrt(6/(in + out)), b = 0; W drawn row by row
    /// of its `(out, in)` (PyTorch) layout.
    GlorotUniform,
    /// LeCun normal: W ~ N(0, 1/in), b = 0; W drawn row by row of its `(out, in)` layout.
    LecunNormal,
}

/// One affine layer `x·W + b` with `W: (in, out)`, `b: (out,)`.
#[derive(Debug)]
pub struct Linear {
    pub w: Tensor,
    pub b: Tensor,
}

impl Linear {
    /// PyTorch's default init ([`Init::Torch`]), f32.
    pub fn new(inp: usize, out: usize, rng: &mut Rng, device: &Device) -> Result<Self> {
        Self::init(inp, out, Init::Torch, DType::F32, rng, device)
    }

    /// A layer drawn by `init`, with parameters of `dtype`.
    pub fn init(
        inp: usize,
        out: usize,
        init: Init,
        dtype: DType,
        rng: &mut Rng,
        device: &Device,
    ) -> Result<Self> {
        let zeros = || Tensor::zeros(out, dtype, device);
        let layer = match init {
            Init::Torch => {
                let bound = 1.0 / (inp as f64).sqrt();
                let w: Vec<f64> = (0..inp * out)
                    .map(|_| rng.uniform_in(-bound, bound))
                    .collect();
                let b: Vec<f64> = (0..out).map(|_| rng.uniform_in(-bound, bound)).collect();
                Self {
                    w: Tensor::from_vec(w, (inp, out), device)?.to_dtype(dtype)?,
                    b: Tensor::from_vec(b, out, device)?.to_dtype(dtype)?,
                }
            }
            Init::GlorotUniform => {
                let a = (6.0 / (inp + out) as f64).sqrt();
                let w: Vec<f64> = (0..inp * out).map(|_| rng.uniform_in(-a, a)).collect();
                let w = Tensor::from_vec(w, (out, inp), device)?.to_dtype(dtype)?;
                Self::from_torch(&w, &zeros()?)?
            }
            Init::LecunNormal => {
                let s = 1.0 / (inp as f64).sqrt();
                let w: Vec<f64> = (0..inp * out).map(|_| s * rng.normal()).collect();
                let w = Tensor::from_vec(w, (out, inp), device)?.to_dtype(dtype)?;
                Self::from_torch(&w, &zeros()?)?
            }
        };
        Ok(layer)
    }

    /// A layer from PyTorch's layout: `weight (out, in)`, `bias (out,)`.
    pub fn from_torch(weight: &Tensor, bias: &Tensor) -> Result<Self> {
        let (out, _) = weight.dims2()?;
        if bias.dims() != [out] {
            bail!(
                "a bias of shape {:?} for a weight of shape {:?}",
                bias.dims(),
                weight.dims()
            );
        }
        Ok(Self {
            w: weight.t()?.contiguous()?,
            b: bias.copy()?,
        })
    }

    /// The weight in PyTorch's layout, `(out, in)`.
    pub fn torch_weight(&self) -> Result<Tensor> {
        self.w.t()?.contiguous()
    }

    pub fn in_dim(&self) -> usize {
        self.w.dims()[0]
    }

    pub fn out_dim(&self) -> usize {
        self.w.dims()[1]
    }

    /// `x·W + b`, then `act` (none for an output layer).
    fn forward(&self, x: &Tensor, act: Option<Activation>) -> Result<Tensor> {
        ops::bias_act(ops::matmul(x, &self.w)?, &self.b, act)
    }

    /// A deep copy (fresh storage), e.g. for a target network.
    pub fn deep_clone(&self) -> Result<Self> {
        Ok(Self {
            w: self.w.copy()?,
            b: self.b.copy()?,
        })
    }
}

/// An MLP: hidden layers with an [`Activation`] (ReLU unless chosen), a linear output layer.
#[derive(Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    pub activation: Activation,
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
    /// A ReLU MLP `sizes[0] → sizes[1] → … → sizes[last]`, PyTorch's init, f32: SAC's.
    pub fn new(sizes: &[usize], rng: &mut Rng, device: &Device) -> Result<Self> {
        Self::with_init(
            sizes,
            Activation::Relu,
            Init::Torch,
            DType::F32,
            rng,
            device,
        )
    }

    /// An MLP `sizes[0] → … → sizes[last]` with the given hidden activation, init and dtype.
    pub fn with_init(
        sizes: &[usize],
        activation: Activation,
        init: Init,
        dtype: DType,
        rng: &mut Rng,
        device: &Device,
    ) -> Result<Self> {
        if sizes.len() < 2 {
            bail!("an MLP needs an input and an output size, got {sizes:?}");
        }
        let layers = sizes
            .windows(2)
            .map(|w| Linear::init(w[0], w[1], init, dtype, rng, device))
            .collect::<Result<_>>()?;
        Ok(Self { layers, activation })
    }

    /// An MLP of existing layers, checking that each one's input is the previous one's output.
    pub fn from_layers(layers: Vec<Linear>, activation: Activation) -> Result<Self> {
        if layers.is_empty() {
            bail!("an MLP needs at least one layer");
        }
        for (i, pair) in layers.windows(2).enumerate() {
            if pair[0].out_dim() != pair[1].in_dim() {
                bail!(
                    "layer {i} has {} outputs, layer {} {} inputs",
                    pair[0].out_dim(),
                    i + 1,
                    pair[1].in_dim()
                );
            }
        }
        Ok(Self { layers, activation })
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

    /// `true` for the weights and `false` for the biases, in the order of [`Mlp::params`]: the
    /// mask for weight decay on weights alone ([`Adam::with_decay_mask`]).
    pub fn weight_mask(&self) -> Vec<bool> {
        self.layers.iter().flat_map(|_| [true, false]).collect()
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
            activation: self.activation,
        })
    }

    /// The activation after layer `i`: the hidden one, none after the output layer.
    fn act_after(&self, i: usize) -> Option<Activation> {
        (i + 1 < self.layers.len()).then_some(self.activation)
    }

    /// The output for a batch `x: (B, in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h, self.act_after(i))?;
        }
        Ok(h)
    }

    /// The output, keeping what [`Mlp::backward`] needs.
    pub fn forward_cached(&self, x: &Tensor) -> Result<(Tensor, MlpCache)> {
        let mut inputs = Vec::with_capacity(self.layers.len());
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            inputs.push(h.clone());
            h = l.forward(&h, self.act_after(i))?;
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
        let ones = Tensor::ones((1, batch), dout.dtype(), dout.device())?;
        let mut dx = None;
        for i in (0..n).rev() {
            let a = &cache.inputs[i];
            let layer = &self.layers[i];
            if param_grads {
                // The transposes are strided views: gemm packs its operands either way, and
                // a copy first costs more than it saves.
                let gw = ops::matmul(&a.t()?, &dz)?;
                // Column sums as a (1,B)·(B,out) matmul: one fast kernel on every device.
                let gb = ops::matmul(&ones, &dz)?.squeeze(0)?;
                grads.push(LinearGrad { w: gw, b: gb });
            }
            if i > 0 || input_grad {
                let da = ops::matmul(&dz, &layer.w.t()?)?;
                if i > 0 {
                    // a = act(z) of the layer below: back through the activation, from its output.
                    dz = ops::activation_backward(da, a, self.activation)?;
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

    /// The hand-written backward pass of an MLP with `activation` and `dtype` equals candle's
    /// autograd to 1e-5.
    fn backward_matches_autograd(activation: Activation, dtype: DType) {
        let dev = Device::Cpu;
        let mut rng = Rng::seed(11);
        let mlp = Mlp::with_init(
            &[5, 32, 16, 3],
            activation,
            Init::Torch,
            dtype,
            &mut rng,
            &dev,
        )
        .unwrap();
        let b = 8;
        let normal = |rng: &mut Rng, shape: (usize, usize)| {
            Tensor::from_vec(rng.normal_vec_f32(shape.0 * shape.1), shape, &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap()
        };
        let x = normal(&mut rng, (b, 5));
        let r = normal(&mut rng, (b, 3));
        let diff = |a: &Tensor, b: &Tensor| {
            max_abs_diff(
                &a.to_dtype(DType::F32).unwrap(),
                &b.to_dtype(DType::F32).unwrap(),
            )
        };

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
                h = match activation {
                    Activation::Relu => h.relu().unwrap(),
                    Activation::Tanh => h.tanh().unwrap(),
                };
            }
        }
        let loss = (&h * &r).unwrap().sum_all().unwrap();
        let store = loss.backward().unwrap();

        let (out, cache) = mlp.forward_cached(&x).unwrap();
        assert_eq!(out.dtype(), dtype);
        assert!(diff(&out, &h) < 1e-6);
        let (grads, dx) = mlp.backward(&cache, &r, true, true).unwrap();
        let grads = flatten_grads(grads);
        for (g, v) in grads.iter().zip(&vars) {
            let want = store.get(v.as_tensor()).unwrap();
            assert_eq!(g.dims(), want.dims());
            let d = diff(g, want);
            assert!(
                d < 1e-5,
                "{activation:?} {dtype:?}: param grad differs by {d}"
            );
        }
        let want_dx = store.get(xv.as_tensor()).unwrap();
        assert!(diff(dx.as_ref().unwrap(), want_dx) < 1e-5);

        // Input gradient alone is the same as with parameter gradients.
        let (none, dx2) = mlp.backward(&cache, &r, false, true).unwrap();
        assert!(none.is_empty());
        assert!(diff(dx.as_ref().unwrap(), dx2.as_ref().unwrap()) < 1e-7);
    }

    #[test]
    fn relu_backward_matches_autograd() {
        backward_matches_autograd(Activation::Relu, DType::F32);
    }

    #[test]
    fn tanh_backward_matches_autograd() {
        backward_matches_autograd(Activation::Tanh, DType::F32);
        // The tabular IRL's MLP runs in f64, on the tensor-op path.
        backward_matches_autograd(Activation::Tanh, DType::F64);
    }

    #[test]
    fn default_is_relu_and_weight_mask_marks_the_weights() {
        let mlp = Mlp::new(&[3, 4, 2], &mut Rng::seed(1), &Device::Cpu).unwrap();
        assert_eq!(mlp.activation, Activation::Relu);
        assert_eq!(Activation::default(), Activation::Relu);
        assert_eq!(mlp.weight_mask(), vec![true, false, true, false]);
        assert!(Mlp::new(&[3], &mut Rng::seed(1), &Device::Cpu).is_err());
        let l = |i, o| Linear::new(i, o, &mut Rng::seed(2), &Device::Cpu).unwrap();
        assert!(Mlp::from_layers(vec![l(3, 4), l(5, 1)], Activation::Tanh).is_err());
        assert!(Mlp::from_layers(vec![], Activation::Tanh).is_err());
    }

    /// PyTorch layout in and out; Glorot and LeCun draw row by row of that layout.
    #[test]
    fn torch_layout_round_trips_and_inits_draw_in_it() {
        let d = Device::Cpu;
        let w = Tensor::arange(0f32, 6.0, &d)
            .unwrap()
            .reshape((2, 3))
            .unwrap();
        let b = Tensor::new(&[1f32, 2.0], &d).unwrap();
        let l = Linear::from_torch(&w, &b).unwrap();
        assert_eq!((l.in_dim(), l.out_dim()), (3, 2));
        assert_eq!(
            l.torch_weight().unwrap().to_vec2::<f32>().unwrap(),
            w.to_vec2::<f32>().unwrap()
        );
        assert!(Linear::from_torch(&w, &Tensor::new(&[1f32], &d).unwrap()).is_err());

        let l = Linear::init(3, 2, Init::GlorotUniform, DType::F32, &mut Rng::seed(4), &d).unwrap();
        let mut rng = Rng::seed(4);
        let a = (6.0f64 / 5.0).sqrt();
        let want: Vec<f32> = (0..6).map(|_| rng.uniform_in(-a, a) as f32).collect();
        let got = l.torch_weight().unwrap().flatten_all().unwrap();
        assert_eq!(got.to_vec1::<f32>().unwrap(), want);
        assert_eq!(l.b.to_vec1::<f32>().unwrap(), vec![0.0; 2]);

        let l = Linear::init(3, 2, Init::LecunNormal, DType::F64, &mut Rng::seed(4), &d).unwrap();
        let mut rng = Rng::seed(4);
        let s = 1.0 / 3f64.sqrt();
        let want: Vec<f64> = (0..6).map(|_| s * rng.normal()).collect();
        let got = l.torch_weight().unwrap().flatten_all().unwrap();
        assert_eq!(got.to_vec1::<f64>().unwrap(), want);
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
