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

impl Mlp {
    /// The gradient penalty `λ · mean_i (‖∇ₓf(xᵢ)‖ − c)²` of a tanh network with one output
    /// at the rows of `x: (B, in)`, with its gradient in the parameters (in the order of
    /// [`Mlp::params`]), and the mean `‖∇ₓf‖`.
    ///
    /// A double backward pass by hand: `∇ₓf` is itself a backward pass (`G_top = W_outᵀ`,
    /// `U_k = G_k ⊙ (1 − A_k²)`, `G_{k−1} = U_k W_{k−1}ᵀ`), and the penalty is differentiated
    /// through it, then through the forward activations `A_k` that the tanh derivatives read.
    pub fn gradient_penalty(
        &self,
        x: &Tensor,
        lambda: f64,
        center: f64,
    ) -> Result<(f64, f64, Vec<Tensor>)> {
        if self.activation != Activation::Tanh || self.out_dim() != 1 {
            bail!("a gradient penalty needs a tanh network with one output");
        }
        let nl = self.layers.len();
        let m = x.dims2()?.0;
        let (_, cache) = self.forward_cached(x)?;
        let a = &cache.inputs; // a[k]: the input of layer k (a[0] = x)
        let d: Vec<Tensor> = (1..nl)
            .map(|k| a[k].sqr()?.affine(-1.0, 1.0))
            .collect::<Result<_>>()?; // d[k − 1] = 1 − a[k]²
        let top = &self.layers[nl - 1].w; // (h, 1)
        let h = top.dims()[0];
        // g[k] = ∂f/∂a[k], u[k] = g[k] ⊙ d[k − 1] (k ≥ 1).
        let mut g: Vec<Tensor> = vec![top.t()?.broadcast_as((m, h))?.contiguous()?; nl];
        let mut u: Vec<Option<Tensor>> = vec![None; nl];
        for k in (1..nl).rev() {
            let uk = (&g[k] * &d[k - 1])?;
            g[k - 1] = ops::matmul(&uk, &self.layers[k - 1].w.t()?)?;
            u[k] = Some(uk);
        }
        let gx = host_rows(&g[0])?;
        let cols = g[0].dims2()?.1;
        let (mut value, mut norm_sum) = (0.0f64, 0.0f64);
        let mut gbar = Vec::with_capacity(m * cols);
        for row in gx.chunks_exact(cols) {
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            value += lambda * (norm - center).powi(2) / m as f64;
            norm_sum += norm;
            let c = 2.0 * lambda * (norm - center) / (m as f64 * norm.max(1e-12));
            gbar.extend(row.iter().map(|v| c * v));
        }
        let mut gbar = Tensor::from_vec(gbar, (m, cols), x.device())?.to_dtype(x.dtype())?;
        let zeros = |t: &Tensor| t.zeros_like();
        let mut gw: Vec<Tensor> = self
            .layers
            .iter()
            .map(|l| zeros(&l.w))
            .collect::<Result<_>>()?;
        // The output bias does not move ∇ₓf: its gradient stays 0.
        let mut gb: Vec<Tensor> = self
            .layers
            .iter()
            .map(|l| zeros(&l.b))
            .collect::<Result<_>>()?;
        // Back through the gradient's chain, bottom up; `abar[k]`: ∂P/∂a[k] through d[k − 1].
        let mut abar: Vec<Option<Tensor>> = vec![None; nl];
        for k in 1..nl {
            let uk = u[k].as_ref().expect("set for k ≥ 1");
            gw[k - 1] = (&gw[k - 1] + ops::matmul(&gbar.t()?, uk)?)?;
            let ubar = ops::matmul(&gbar, &self.layers[k - 1].w)?;
            let dbar = (&ubar * &g[k])?;
            abar[k] = Some((&a[k] * &dbar)?.affine(-2.0, 0.0)?);
            gbar = (&ubar * &d[k - 1])?;
        }
        gw[nl - 1] = (&gw[nl - 1] + gbar.sum_keepdim(0)?.t()?)?;
        // Then back through the forward pass that made the a[k], top down.
        let mut carried: Option<Tensor> = None;
        for k in (1..nl).rev() {
            let mut tot = abar[k].take().expect("set for k ≥ 1");
            if let Some(c) = carried.take() {
                tot = (tot + c)?;
            }
            let zbar = (&tot * &d[k - 1])?;
            gw[k - 1] = (&gw[k - 1] + ops::matmul(&a[k - 1].t()?, &zbar)?)?;
            gb[k - 1] = zbar.sum(0)?; // b[k − 1] reaches P only through a[k]
            if k > 1 {
                carried = Some(ops::matmul(&zbar, &self.layers[k - 1].w.t()?)?);
            }
        }
        let grads = gw.into_iter().zip(gb).flat_map(|(w, b)| [w, b]).collect();
        Ok((value, norm_sum / m.max(1) as f64, grads))
    }
}

/// A 2-D tensor's values as f64, row-major.
fn host_rows(t: &Tensor) -> Result<Vec<f64>> {
    t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()
}

/// Flattens [`LinearGrad`]s into the order of [`Mlp::params`].
pub fn flatten_grads(grads: Vec<LinearGrad>) -> Vec<Tensor> {
    grads.into_iter().flat_map(|g| [g.w, g.b]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// `Mlp::gradient_penalty`'s parameter gradient equals central differences of the penalty
    /// recomputed from the single backward pass (`∇ₓf` by [`Mlp::backward`]), in f64, for one,
    /// two and three layers.
    #[test]
    fn gradient_penalty_matches_finite_differences() {
        let dev = Device::Cpu;
        for sizes in [vec![4, 1], vec![4, 6, 1], vec![4, 5, 3, 1]] {
            let mut rng = Rng::seed(5);
            let mlp = Mlp::with_init(
                &sizes,
                Activation::Tanh,
                Init::Torch,
                DType::F64,
                &mut rng,
                &dev,
            )
            .unwrap();
            let x: Vec<f64> = (0..7 * 4).map(|_| rng.normal()).collect();
            let x = Tensor::from_vec(x, (7, 4), &dev).unwrap();
            let (lambda, center) = (3.0, 1.0);
            let penalty = |m: &Mlp| -> f64 {
                let (out, cache) = m.forward_cached(&x).unwrap();
                let (_, gx) = m
                    .backward(&cache, &out.ones_like().unwrap(), false, true)
                    .unwrap();
                let gx = host_rows(&gx.unwrap()).unwrap();
                gx.chunks_exact(4)
                    .map(|r| (r.iter().map(|v| v * v).sum::<f64>().sqrt() - center).powi(2))
                    .sum::<f64>()
                    * lambda
                    / 7.0
            };
            let (value, norm, grads) = mlp.gradient_penalty(&x, lambda, center).unwrap();
            assert!((value - penalty(&mlp)).abs() < 1e-10, "{sizes:?}: value");
            assert!(norm > 0.0);
            let h = 1e-6;
            let mut checked = 0;
            for (k, g) in grads.iter().enumerate() {
                let g = host_rows(&g.flatten_all().unwrap().unsqueeze(0).unwrap()).unwrap();
                for (i, &ana) in g.iter().enumerate() {
                    let moved = |dx: f64| {
                        let mut c = mlp.deep_clone().unwrap();
                        let p = &mut c.params_mut()[k];
                        let mut v = p.flatten_all().unwrap().to_vec1::<f64>().unwrap();
                        v[i] += dx;
                        **p = Tensor::from_vec(v, p.dims(), &dev).unwrap();
                        penalty(&c)
                    };
                    let num = (moved(h) - moved(-h)) / (2.0 * h);
                    assert!(
                        (num - ana).abs() < 1e-6 * (1.0 + num.abs()),
                        "{sizes:?} param {k} [{i}]: numeric {num} vs analytic {ana}"
                    );
                    checked += 1;
                }
            }
            assert_eq!(checked, mlp.num_params());
        }
    }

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
