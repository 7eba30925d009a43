//! Adam over a variable store, with its moment estimates kept as named
//! tensors so checkpoints can save and restore them exactly.

use tch::{Tensor, nn};

use crate::fused::{self, AdamHyper, FusedOpError};

/// Adam (PyTorch's semantics, no weight decay).
#[derive(Debug)]
pub struct Adam {
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    /// Adam on every trainable variable of `vs`.
    pub fn new(vs: &nn::VarStore, lr: f64) -> Self {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let m = named.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = named.iter().map(|(_, p)| p.zeros_like()).collect();
        let (names, params) = named.into_iter().unzip();
        Self {
            names,
            params,
            m,
            v,
            step: 0,
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Backpropagates `loss` to the parameters that require gradients and
    /// steps each one that received a gradient (frozen ones are left alone).
    /// The gradients are returned by the autograd engine rather than
    /// accumulated into `.grad` (no zeroing and adding into a buffer per
    /// parameter and step), and the step is libtorch's fused Adam: per
    /// parameter one pass over it, its gradient and both moments.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<(), FusedOpError> {
        let live: Vec<usize> = (0..self.params.len())
            .filter(|&i| self.params[i].requires_grad())
            .collect();
        let inputs: Vec<&Tensor> = live.iter().map(|&i| &self.params[i]).collect();
        let grads = Tensor::run_backward(&[loss], &inputs, false, false);
        let stepped: Vec<(usize, &Tensor)> = live
            .iter()
            .zip(&grads)
            .filter(|(_, g)| g.defined())
            .map(|(&i, g)| (i, g))
            .collect();
        self.step += 1;
        fused::adam_step(
            &stepped
                .iter()
                .map(|&(i, _)| &self.params[i])
                .collect::<Vec<_>>(),
            &stepped.iter().map(|&(_, g)| g).collect::<Vec<_>>(),
            &stepped.iter().map(|&(i, _)| &self.m[i]).collect::<Vec<_>>(),
            &stepped.iter().map(|&(i, _)| &self.v[i]).collect::<Vec<_>>(),
            self.step,
            AdamHyper {
                lr: self.lr,
                beta1: self.beta1,
                beta2: self.beta2,
                eps: self.eps,
            },
        )
    }

    /// The moment estimates and step counter as named tensors, under `prefix`.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.names.len() + 1);
        for ((name, m), v) in self.names.iter().zip(&self.m).zip(&self.v) {
            out.push((format!("{prefix}.m.{name}"), m.shallow_clone()));
            out.push((format!("{prefix}.v.{name}"), v.shallow_clone()));
        }
        out.push((
            format!("{prefix}.step"),
            Tensor::from_slice(&[self.step as i64]),
        ));
        out
    }

    /// Restores what [`Adam::state`] produced; `get` looks a name up.
    pub fn load_state(
        &mut self,
        prefix: &str,
        get: &dyn Fn(&str) -> Option<Tensor>,
    ) -> Result<(), String> {
        for ((name, m), v) in self.names.iter().zip(&mut self.m).zip(&mut self.v) {
            for (kind, dst) in [("m", &mut *m), ("v", &mut *v)] {
                let key = format!("{prefix}.{kind}.{name}");
                let src = get(&key).ok_or_else(|| format!("missing {key}"))?;
                if src.size() != dst.size() {
                    return Err(format!(
                        "{key}: shape {:?}, expected {:?}",
                        src.size(),
                        dst.size()
                    ));
                }
                tch::no_grad(|| dst.copy_(&src));
            }
        }
        let key = format!("{prefix}.step");
        let step = get(&key).ok_or_else(|| format!("missing {key}"))?;
        self.step = step.int64_value(&[0]).max(0) as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn matches_adam_by_hand_on_one_parameter() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[1], nn::Init::Const(1.0));
        let mut opt = Adam::new(&vs, 0.1);
        // loss = 3 w  => g = 3 every step; Adam's first step moves by exactly lr.
        opt.backward_step(&(&w * 3.0).sum(Kind::Float))
            .expect("step");
        assert!((w.double_value(&[0]) - 0.9).abs() < 1e-6);
        opt.backward_step(&(&w * 3.0).sum(Kind::Float))
            .expect("step");
        // With a constant gradient the bias-corrected step stays lr.
        assert!(
            (w.double_value(&[0]) - 0.8).abs() < 1e-5,
            "{}",
            w.double_value(&[0])
        );
        assert_eq!(opt.steps(), 2);
    }
}
