//! SGD with momentum and weight decay, PyTorch's formulation (dampening 0): for each parameter
//! `b = momentum b + (grad + wd p)`, `p -= lr b`. Ours rather than tch's so that the momentum
//! buffers can be checkpointed and a resumed run continues exactly. The decay is per parameter,
//! so that biases can be left undecayed (`train.decay_biases`).

use tch::{Kind, Tensor};

/// The optimiser state: one momentum buffer per parameter, in the parameters' order.
#[derive(Debug)]
pub struct Sgd {
    /// Momentum factor.
    pub momentum: f64,
    /// Momentum buffers.
    pub buffers: Vec<Tensor>,
    /// The step's factors as 0-dim tensors of the parameters' kind (`addcmul_` multiplies by
    /// them in the same pass that adds), which keep the step free of temporaries the size of a
    /// parameter: each parameter's L2 weight decay, made once (`None`: not decayed); the
    /// gradients' scale and minus the learning rate, refilled each step.
    decays: Vec<Option<Tensor>>,
    scale: Tensor,
    neg_lr: Tensor,
}

impl Sgd {
    /// Zeroed buffers for `params`, every one decayed by `weight_decay`.
    pub fn new(params: &[Tensor], momentum: f64, weight_decay: f64) -> Self {
        Self::with_decays(params, momentum, vec![weight_decay; params.len()])
    }

    /// Zeroed buffers for `named` parameters, decayed by `weight_decay` except the biases
    /// (names ending in `bias`) unless `decay_biases`. The paper's MatConvNet decays what each
    /// parameter's `weightDecay` factor says (1 by default in its DagNN, biases included).
    pub fn for_named(
        named: &[(String, Tensor)],
        momentum: f64,
        weight_decay: f64,
        decay_biases: bool,
    ) -> Self {
        let params: Vec<Tensor> = named.iter().map(|(_, t)| t.shallow_clone()).collect();
        let decays = named
            .iter()
            .map(|(name, _)| if decay_biases || !is_bias(name) { weight_decay } else { 0.0 })
            .collect();
        Self::with_decays(&params, momentum, decays)
    }

    fn with_decays(params: &[Tensor], momentum: f64, weight_decay: Vec<f64>) -> Self {
        let kind = params.first().map_or(Kind::Float, Tensor::kind);
        let factor = |x: f64| Tensor::from(x).to_kind(kind);
        Self {
            momentum,
            decays: weight_decay.iter().map(|&d| (d != 0.0).then(|| factor(d))).collect(),
            buffers: params.iter().map(Tensor::zeros_like).collect(),
            scale: factor(1.0),
            neg_lr: factor(0.0),
        }
    }

    /// Clears the gradients of `params`.
    pub fn zero_grad(params: &[Tensor]) {
        for p in params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// The global L2 norm of the gradients (each tensor's norm by libtorch's reduction, which
    /// squares nothing into a copy; their squares summed in f64).
    pub fn grad_norm(params: &[Tensor]) -> f64 {
        params
            .iter()
            .map(|p| p.grad())
            .filter(Tensor::defined)
            .map(|g| g.norm().double_value(&[]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// One update with learning rate `lr`; gradients are first scaled by `grad_scale`.
    /// Four in-place passes per parameter and no temporaries: `b *= momentum`,
    /// `b += grad_scale g`, `b += decay p`, `p += -lr b` (the gradients are left as they are).
    pub fn step(&mut self, params: &[Tensor], lr: f64, grad_scale: f64) {
        tch::no_grad(|| {
            let _ = self.scale.fill_(grad_scale);
            let _ = self.neg_lr.fill_(-lr);
            for ((p, b), decay) in params.iter().zip(&mut self.buffers).zip(&self.decays) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = b.g_mul_scalar_(self.momentum).addcmul_(&g, &self.scale);
                if let Some(decay) = decay {
                    let _ = b.addcmul_(p, decay);
                }
                let _ = p.shallow_clone().addcmul_(b, &self.neg_lr);
            }
        });
    }
}

/// Whether a parameter name (tch's `path.bias`) names a bias.
fn is_bias(name: &str) -> bool {
    name.rsplit('.').next() == Some("bias")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One step on f(p) = sum(p^2) / 2 (grad = p) against the formula by hand.
    #[test]
    fn matches_pytorch_sgd() {
        let p = Tensor::from_slice(&[1.0f64, -2.0]).set_requires_grad(true);
        let params = vec![p.shallow_clone()];
        let mut sgd = Sgd::new(&params, 0.9, 0.1);
        for _ in 0..2 {
            Sgd::zero_grad(&params);
            (&p * &p).sum(tch::Kind::Double).g_mul_scalar(0.5).backward();
            sgd.step(&params, 0.5, 1.0);
        }
        // Step 1: b = 1.1 p0, p1 = p0 (1 - 0.55) = 0.45 p0.
        // Step 2: b = 0.9 * 1.1 p0 + 1.1 * 0.45 p0 = 1.485 p0, p2 = 0.45 p0 - 0.7425 p0 = -0.2925 p0.
        let want = [-0.2925, 0.585];
        for (i, w) in want.iter().enumerate() {
            assert!((p.double_value(&[i as i64]) - w).abs() < 1e-12);
        }
    }

    /// The gradient norm over tensors, and a scaled step (the clipping path): with momentum 0,
    /// `p1 = p0 - lr (s g + wd p0)`; the gradients themselves stay unscaled.
    #[test]
    fn scaled_step_and_gradient_norm() {
        let a = Tensor::from_slice(&[3.0f64, 0.0]).set_requires_grad(true);
        let b = Tensor::from_slice(&[4.0f64]).set_requires_grad(true);
        let params = vec![a.shallow_clone(), b.shallow_clone()];
        let mut sgd = Sgd::new(&params, 0.0, 0.1);
        Sgd::zero_grad(&params);
        // grad a = (3, 0), grad b = (4): norm 5.
        ((&a * &a).sum(tch::Kind::Double) * 0.5 + (&b * &b).sum(tch::Kind::Double) * 0.5).backward();
        assert!((Sgd::grad_norm(&params) - 5.0).abs() < 1e-12);
        sgd.step(&params, 0.5, 0.2);
        // a0 = 3: 3 - 0.5 (0.2 * 3 + 0.1 * 3) = 2.55; b0 = 4: 4 - 0.5 (0.8 + 0.4) = 3.4.
        assert!((a.double_value(&[0]) - 2.55).abs() < 1e-12 && a.double_value(&[1]) == 0.0);
        assert!((b.double_value(&[0]) - 3.4).abs() < 1e-12);
        assert!((a.grad().double_value(&[0]) - 3.0).abs() < 1e-12, "gradients are not scaled in place");
    }

    /// Without bias decay, a bias with no gradient keeps its value while a weight shrinks.
    #[test]
    fn biases_are_left_undecayed_when_asked() {
        let w = Tensor::from_slice(&[1.0f64]).set_requires_grad(true);
        let b = Tensor::from_slice(&[1.0f64]).set_requires_grad(true);
        let named =
            vec![("fc.weight".to_string(), w.shallow_clone()), ("fc.bias".to_string(), b.shallow_clone())];
        let params: Vec<Tensor> = named.iter().map(|(_, t)| t.shallow_clone()).collect();
        for (decay_biases, want_b) in [(true, 0.9), (false, 1.0)] {
            tch::no_grad(|| {
                let _ = w.shallow_clone().fill_(1.0);
                let _ = b.shallow_clone().fill_(1.0);
            });
            let mut sgd = Sgd::for_named(&named, 0.0, 0.1, decay_biases);
            Sgd::zero_grad(&params);
            // Zero gradients: only the decay moves the parameters.
            ((&w + &b) * 0.0).sum(tch::Kind::Double).backward();
            sgd.step(&params, 1.0, 1.0);
            assert!((w.double_value(&[0]) - 0.9).abs() < 1e-12);
            assert!((b.double_value(&[0]) - want_b).abs() < 1e-12, "decay_biases {decay_biases}");
        }
        assert!(is_bias("model.fc.bias") && !is_bias("model.fc.weight") && !is_bias("model.biases"));
    }
}
