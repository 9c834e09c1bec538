//! Backpropagation that also collects the weight gradients of whole-block graph nodes.
//!
//! A whole Mamba block runs as one candle graph node ([`crate::ops::concat_block`]) whose
//! inputs are the activations only; its backward computes the gradients of the block's weights
//! itself and hands them over here. [`backward`] runs candle's backward and adds them to the
//! gradient store, so optimisers see every parameter. Training code calls [`backward`] instead
//! of `Tensor::backward`.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, TensorId};
use std::cell::{Cell, RefCell};
use std::collections::HashMap;

thread_local! {
    /// Weight gradients handed over during the backward running on this thread, by weight.
    static PENDING: RefCell<HashMap<TensorId, (Tensor, Tensor)>> = RefCell::new(HashMap::new());
    /// Whether a [`backward`] is running on this thread.
    static ACTIVE: Cell<bool> = const { Cell::new(false) };
}

/// Hands over the gradient of `weight` from a graph node's backward (summed with any earlier
/// one for the same weight in this backward). Outside [`backward`] (a plain `Tensor::backward`,
/// which would drop the gradient) this is an error saying so.
pub(crate) fn deliver(weight: &Tensor, grad: Tensor) -> Result<()> {
    if !ACTIVE.with(Cell::get) {
        candle_core::bail!(
            "a whole Mamba block node computed its weights' gradients outside \
             madiff_model::autograd::backward; call that instead of Tensor::backward"
        );
    }
    PENDING.with(|p| {
        let mut p = p.borrow_mut();
        match p.remove(&weight.id()) {
            Some((w, prev)) => p.insert(w.id(), (w, (prev + grad)?)),
            None => p.insert(weight.id(), (weight.clone(), grad)),
        };
        Ok(())
    })
}

/// The gradients of `loss` with respect to every variable it depends on: candle's backward,
/// plus the weight gradients that whole-block nodes computed.
pub fn backward(loss: &Tensor) -> Result<GradStore> {
    PENDING.with(|p| p.borrow_mut().clear());
    let was = ACTIVE.with(|a| a.replace(true));
    let grads = loss.backward();
    ACTIVE.with(|a| a.set(was));
    let pending: Vec<_> = PENDING.with(|p| p.borrow_mut().drain().map(|(_, v)| v).collect());
    let mut grads = grads?;
    for (w, g) in pending {
        let g = match grads.remove(&w) {
            Some(prev) => (prev + g)?,
            None => g,
        };
        grads.insert(&w, g);
    }
    Ok(grads)
}
