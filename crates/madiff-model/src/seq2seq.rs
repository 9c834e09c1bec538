//! The Seq2Seq baseline (Sutskever et al. 2014, as listed by the paper's
//! baselines): a GRU encoder over the observed waypoints (plus the visual features of each
//! observed frame, pooled over cells) and a GRU decoder rolling the future waypoints out one by
//! one, each step fed its own previous prediction.
//!
//! It takes the same [`Batch`] and [`Masks`] as MADiff and keeps its parameters in a
//! [`ParamStore`] (names under `seq2seq.`), so the same AdamW trains it. Deterministic: the
//! forward pass draws nothing.
//!
//! Per clip with n_obs observed and n valid frames (padded to L):
//! * encoder, l = 0…n_obs−1: h ← GRU_enc([φ(p_l), ψ(ḡ_l)], h), h starting at 0, φ(p) =
//!   GELU(W_p·p + b), ψ(ḡ) = GELU(W_g·ḡ + b) with ḡ_l the feature map of frame l averaged over
//!   its h·w cells (omitted with `use_visual` false);
//! * decoder, k = 0, 1, …: s ← GRU_dec(φ(p̂_{k−1}), s) with s starting at the encoder state and
//!   p̂_{−1} the last observed waypoint, then p̂_k = p̂_{k−1} + W_o·s + b (a displacement head),
//!   placed at frame n_obs + k.
//!
//! GRU cell as PyTorch's `nn.GRUCell`: r = σ(W_ir x + b_ir + W_hr h + b_hr),
//! z = σ(W_iz x + b_iz + W_hz h + b_hz), n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)),
//! h' = (1 − z) ⊙ n + z ⊙ h, weights U(±1/√hidden).

use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::linear::Linear;
use crate::madiff::{Batch, Masks};
use crate::params::{Init, ParamStore, Scope};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// Sizes of a Seq2Seq baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Seq2SeqConfig {
    /// Width of the GRU states.
    pub hidden: usize,
    /// Width of each input embedding (waypoint and, when used, visual).
    pub embed: usize,
    /// Channels of the visual feature maps (GLIP: 256).
    pub visual_channels: usize,
    /// Height of the visual feature maps (GLIP P7: 7).
    pub visual_h: usize,
    /// Width of the visual feature maps (GLIP P7: 12).
    pub visual_w: usize,
    /// Whether the encoder sees the pooled visual features (false: waypoints only).
    #[serde(default = "default_true")]
    pub use_visual: bool,
}

fn default_true() -> bool {
    true
}

impl Seq2SeqConfig {
    /// A baseline for the inputs of a MADiff configuration (its feature-map shape and visual
    /// switch) with GRU width `hidden` and embeddings of width hidden/2 (at least 1).
    pub fn for_model(cfg: &ModelConfig, hidden: usize) -> Self {
        Self {
            hidden,
            embed: (hidden / 2).max(1),
            visual_channels: cfg.visual_channels,
            visual_h: cfg.visual_h,
            visual_w: cfg.visual_w,
            use_visual: cfg.use_visual,
        }
    }

    /// Checks that every size is positive, naming the first bad field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let fields = [
            ("hidden", self.hidden),
            ("embed", self.embed),
            ("visual_channels", self.visual_channels),
            ("visual_h", self.visual_h),
            ("visual_w", self.visual_w),
        ];
        match fields.iter().find(|(_, v)| *v == 0) {
            Some((name, _)) => Err(format!("seq2seq config field `{name}` must be positive")),
            None => Ok(()),
        }
    }
}

/// σ(x) = (1 + tanh(x/2))/2, exact and differentiable through candle's tanh.
fn sigmoid(x: &Tensor) -> candle_core::Result<Tensor> {
    (x * 0.5)?.tanh()?.affine(0.5, 0.5)
}

/// A GRU cell with PyTorch's parameter layout: `weight_ih` (3H, in), `weight_hh` (3H, H),
/// `bias_ih`, `bias_hh` (3H), gates in the order r, z, n.
#[derive(Debug, Clone)]
struct GruCell {
    ih: Linear,
    hh: Linear,
    hidden: usize,
}

impl GruCell {
    fn new(s: &Scope, d_in: usize, hidden: usize) -> Result<Self> {
        let init = || Init::Uniform(1.0 / (hidden as f32).sqrt());
        let w_ih = s.param("weight_ih", &[3 * hidden, d_in], init())?;
        let w_hh = s.param("weight_hh", &[3 * hidden, hidden], init())?;
        let b_ih = s.param("bias_ih", &[3 * hidden], init())?;
        let b_hh = s.param("bias_hh", &[3 * hidden], init())?;
        Ok(Self {
            ih: Linear::from_parts(w_ih, Some(b_ih)),
            hh: Linear::from_parts(w_hh, Some(b_hh)),
            hidden,
        })
    }

    /// W_ih·x + b_ih for any leading shape (…, in) → (…, 3H): the input half, computable for
    /// every step at once.
    fn input_gates(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.ih.forward(x)
    }

    /// One step from precomputed input gates gi (B, 3H) and state h (B, H).
    fn step(&self, gi: &Tensor, h: &Tensor) -> candle_core::Result<Tensor> {
        let hd = self.hidden;
        let gh = self.hh.forward(h)?;
        let r = sigmoid(&(gi.narrow(1, 0, hd)? + gh.narrow(1, 0, hd)?)?)?;
        let z = sigmoid(&(gi.narrow(1, hd, hd)? + gh.narrow(1, hd, hd)?)?)?;
        let n = (gi.narrow(1, 2 * hd, hd)? + (r * gh.narrow(1, 2 * hd, hd)?)?)?.tanh()?;
        // h' = (1 − z)·n + z·h = n + z·(h − n)
        &n + (z * (h - &n)?)?
    }
}

/// The Seq2Seq baseline: `seq2seq.{loc_embed, visual_embed, encoder, decoder, head}.*`.
#[derive(Debug, Clone)]
pub struct Seq2Seq {
    cfg: Seq2SeqConfig,
    loc_embed: Linear,
    visual_embed: Option<Linear>,
    encoder: GruCell,
    decoder: GruCell,
    head: Linear,
}

/// A constant (B, L) float tensor with `ones[b]` (if any) set to 1 in row b.
fn one_hot_rows(ones: &[Option<usize>], len: usize, device: &Device) -> candle_core::Result<Tensor> {
    let mut v = vec![0f32; ones.len() * len];
    for (b, l) in ones.iter().enumerate() {
        if let Some(l) = l.filter(|&l| l < len) {
            v[b * len + l] = 1.0;
        }
    }
    Tensor::from_vec(v, (ones.len(), len), device)
}

impl Seq2Seq {
    /// The baseline for the inputs of `model` with GRU width `hidden`
    /// ([`Seq2SeqConfig::for_model`]), parameters created in `store`.
    pub fn new(model: &ModelConfig, hidden: usize, store: &ParamStore) -> Result<Self> {
        Self::from_config(&Seq2SeqConfig::for_model(model, hidden), store)
    }

    /// Creates every parameter in `store` (PyTorch default initialisations, drawn from the
    /// store's seed).
    pub fn from_config(cfg: &Seq2SeqConfig, store: &ParamStore) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let s = store.root().pp("seq2seq");
        let (h, e) = (cfg.hidden, cfg.embed);
        let loc_embed = Linear::new(&s.pp("loc_embed"), 2, e, true)?;
        let visual_embed = match cfg.use_visual {
            true => Some(Linear::new(&s.pp("visual_embed"), cfg.visual_channels, e, true)?),
            false => None,
        };
        let enc_in = if cfg.use_visual { 2 * e } else { e };
        Ok(Self {
            cfg: cfg.clone(),
            loc_embed,
            visual_embed,
            encoder: GruCell::new(&s.pp("encoder"), enc_in, h)?,
            decoder: GruCell::new(&s.pp("decoder"), e, h)?,
            head: Linear::new(&s.pp("head"), h, 2, true)?,
        })
    }

    /// The configuration the baseline was built from.
    pub fn config(&self) -> &Seq2SeqConfig {
        &self.cfg
    }

    /// Checks the batch and masks, naming the first bad field (`visual` only with visual input).
    fn check(&self, b: &Batch, masks: &Masks) -> Result<(usize, usize)> {
        let (bs, l, two) = b
            .traj
            .dims3()
            .map_err(|_| Error::input("traj", format!("shape {:?}, expected (B, L, 2)", b.traj.dims())))?;
        if two != 2 {
            return Err(Error::input("traj", format!("shape {:?}, expected (B, L, 2)", b.traj.dims())));
        }
        let c = &self.cfg;
        let mut checks = vec![("traj", &b.traj)];
        if c.use_visual {
            let want = [bs, l, c.visual_channels, c.visual_h, c.visual_w];
            if b.visual.dims() != want {
                return Err(Error::input(
                    "visual",
                    format!("shape {:?}, expected {want:?}", b.visual.dims()),
                ));
            }
            checks.push(("visual", &b.visual));
        }
        for (name, t) in checks {
            let bad = t.flatten_all()?.to_vec1::<f32>()?.iter().position(|v| !v.is_finite());
            if let Some(i) = bad {
                return Err(Error::input(name, format!("non-finite value at flat index {i}")));
            }
        }
        if masks.obs.dims() != [bs, l] || masks.n_obs.len() != bs {
            return Err(Error::input(
                "masks",
                format!("observed mask {:?} for a batch of shape ({bs}, {l})", masks.obs.dims()),
            ));
        }
        Ok((bs, l))
    }

    /// Waypoints (B, L, 2): the observed ones copied on past slots, the rolled-out predictions on
    /// future slots, zeros on padding.
    pub fn predict(&self, batch: &Batch, masks: &Masks) -> Result<Tensor> {
        let (bs, l) = self.check(batch, masks)?;
        let dev = batch.traj.device();
        let obs = masks.obs.unsqueeze(2)?;
        let past = batch.traj.broadcast_mul(&obs)?;

        // Encoder inputs for every frame at once; only observed frames update the state.
        let loc = self.loc_embed.forward(&past)?.gelu_erf()?;
        let x = match &self.visual_embed {
            Some(lin) => {
                let c = self.cfg.visual_channels;
                let cells = self.cfg.visual_h * self.cfg.visual_w;
                let pooled = batch.visual.reshape((bs, l, c, cells))?.mean(3)?;
                Tensor::cat(&[&loc, &lin.forward(&pooled)?.gelu_erf()?], 2)?
            }
            None => loc,
        };
        let gi = self.encoder.input_gates(&x)?; // (B, L, 3H)
        let max_obs = masks.n_obs.iter().copied().max().unwrap_or(0).min(l);
        let mut h = Tensor::zeros((bs, self.cfg.hidden), candle_core::DType::F32, dev)?;
        for step in 0..max_obs {
            let keep = masks.obs.narrow(1, step, 1)?; // (B, 1): 1 while step < n_obs
            let next = self.encoder.step(&gi.narrow(1, step, 1)?.squeeze(1)?, &h)?;
            h = (&h + keep.broadcast_mul(&(next - &h)?)?)?;
        }

        // Decoder: from the last observed waypoint (the origin when nothing was observed).
        let last: Vec<Option<usize>> = masks.n_obs.iter().map(|&n| n.checked_sub(1)).collect();
        let mut prev = past.broadcast_mul(&one_hot_rows(&last, l, dev)?.unsqueeze(2)?)?.sum(1)?; // (B, 2)
        let min_obs = masks.n_obs.iter().copied().min().unwrap_or(l).min(l);
        let mut future = Tensor::zeros((bs, l, 2), candle_core::DType::F32, dev)?;
        for k in 0..l - min_obs {
            let e = self.loc_embed.forward(&prev)?.gelu_erf()?;
            h = self.decoder.step(&self.decoder.input_gates(&e)?, &h)?;
            prev = (&prev + self.head.forward(&h)?)?;
            let at: Vec<Option<usize>> = masks.n_obs.iter().map(|&n| Some(n + k)).collect();
            let place = one_hot_rows(&at, l, dev)?.unsqueeze(2)?;
            future = (future + place.broadcast_mul(&prev.unsqueeze(1)?)?)?;
        }
        Ok((past + future.broadcast_mul(&masks.future.unsqueeze(2)?)?)?)
    }

    /// Masked MSE over the future valid slots: Σ future·‖p̂ − p‖² / (2·Σ future), a scalar (0
    /// for a batch without future frames).
    pub fn loss(&self, batch: &Batch, masks: &Masks) -> Result<Tensor> {
        let pred = self.predict(batch, masks)?;
        let fut = masks.future.unsqueeze(2)?;
        let sq = (pred - &batch.traj)?.sqr()?.broadcast_mul(&fut)?.sum_all()?;
        let slots = masks.future.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
        Ok((sq / (2.0 * slots))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::{NoiseSource, SeededNoise};

    fn cfg() -> Seq2SeqConfig {
        Seq2SeqConfig { hidden: 8, embed: 4, visual_channels: 3, visual_h: 2, visual_w: 2, use_visual: true }
    }

    fn batch(n_valid: &[usize], len: usize) -> Batch {
        let dev = Device::Cpu;
        let mut rng = SeededNoise::new(1);
        let b = n_valid.len();
        Batch {
            traj: (rng.draw(&[b, len, 2], &dev).unwrap() * 0.2).unwrap(),
            visual: rng.draw(&[b, len, 3, 2, 2], &dev).unwrap(),
            motion: Tensor::zeros((b, len, 3, 3), candle_core::DType::F32, &dev).unwrap(),
            n_valid: n_valid.to_vec(),
        }
    }

    #[test]
    fn sigmoid_matches_the_logistic_function() {
        let x = Tensor::new(&[-3f32, 0., 2.], &Device::Cpu).unwrap();
        let y: Vec<f32> = sigmoid(&x).unwrap().to_vec1().unwrap();
        for (v, x) in y.iter().zip([-3f32, 0., 2.]) {
            assert!((v - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6);
        }
    }

    #[test]
    fn prediction_keeps_the_past_and_zeroes_padding() {
        let store = ParamStore::new(&Device::Cpu, 2, false);
        let model = Seq2Seq::from_config(&cfg(), &store).unwrap();
        let b = batch(&[10, 6], 10);
        let masks = Masks::new(&b.n_valid, 10, &Device::Cpu).unwrap();
        let p = model.predict(&b, &masks).unwrap();
        assert_eq!(p.dims(), &[2, 10, 2]);
        let pv: Vec<f32> = p.flatten_all().unwrap().to_vec1().unwrap();
        let tv: Vec<f32> = b.traj.flatten_all().unwrap().to_vec1().unwrap();
        // Clip 1: n = 6, n_obs = 3; slots 0..3 copied, 3..6 predicted, 6..10 zero.
        let at = |l: usize, c: usize| (10 + l) * 2 + c;
        assert_eq!(pv[at(2, 0)], tv[at(2, 0)]);
        assert!(pv[at(4, 0)] != 0.0 && pv[at(4, 0)] != tv[at(4, 0)]);
        assert!((6..10).all(|l| pv[at(l, 0)] == 0.0 && pv[at(l, 1)] == 0.0));
    }

    #[test]
    fn wrong_shapes_name_the_field() {
        let store = ParamStore::new(&Device::Cpu, 2, false);
        let model = Seq2Seq::from_config(&cfg(), &store).unwrap();
        let mut b = batch(&[6], 6);
        let masks = Masks::new(&b.n_valid, 6, &Device::Cpu).unwrap();
        b.visual = Tensor::zeros((1, 6, 4, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(model.loss(&b, &masks).unwrap_err().to_string().contains("visual"));
        let b = batch(&[6], 6);
        let other = Masks::new(&[6], 8, &Device::Cpu).unwrap();
        assert!(model.predict(&b, &other).unwrap_err().to_string().contains("masks"));
        let bad = Seq2SeqConfig { embed: 0, ..cfg() };
        assert!(Seq2Seq::from_config(&bad, &store).unwrap_err().to_string().contains("embed"));
    }
}
