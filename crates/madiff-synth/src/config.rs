//! Knobs of the synthetic world: clip count, seed, frame size and rate, clip length, split mix,
//! the world preset.

use crate::ego::{EgoBehaviour, WorldPreset};
use crate::error::SynthError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Fractions of clips per split (they are normalised to sum to 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SplitMix {
    /// Seen scenes, training records.
    pub train: f64,
    /// Seen scenes, validation record.
    pub val: f64,
    /// Seen scenes, test records.
    pub test: f64,
    /// Unseen scenes 13–15: a visually different scene family.
    pub test_unseen: f64,
}

impl Default for SplitMix {
    /// 70 % train, 10 % val, 10 % test, 10 % test_unseen.
    fn default() -> Self {
        Self { train: 0.7, val: 0.1, test: 0.1, test_unseen: 0.1 }
    }
}

impl SplitMix {
    /// Parse `"train,val,test,test_unseen"` fractions or weights, e.g. `0.7,0.1,0.1,0.1`.
    pub fn parse(s: &str) -> Result<Self, SynthError> {
        let bad = |why: &str| SynthError::Config(format!("--split-mix {s:?}: {why}"));
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(bad("expected four comma-separated weights train,val,test,test_unseen"));
        }
        let mut w = [0.0; 4];
        for (slot, p) in w.iter_mut().zip(&parts) {
            *slot = p.parse::<f64>().map_err(|_| bad(&format!("{p:?} is not a number")))?;
        }
        let mix = Self { train: w[0], val: w[1], test: w[2], test_unseen: w[3] };
        mix.validate().map_err(|e| bad(&e))?;
        Ok(mix)
    }

    /// Weights are finite, non-negative and not all zero.
    pub fn validate(&self) -> Result<(), String> {
        let w = self.weights();
        if w.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err("weights must be finite and non-negative".into());
        }
        if w.iter().sum::<f64>() <= 0.0 {
            return Err("weights must not all be zero".into());
        }
        Ok(())
    }

    /// The weights in split order (train, val, test, test_unseen).
    pub fn weights(&self) -> [f64; 4] {
        [self.train, self.val, self.test, self.test_unseen]
    }
}

/// Everything that determines a synthetic dataset; equal configs give identical bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    /// Number of clips.
    pub clips: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Frames per second (sets the time scale of head and hand motion).
    pub fps: f64,
    /// Frames per clip.
    pub frames: usize,
    /// Share of clips per split.
    pub split_mix: SplitMix,
    /// Folder of real photos used as extra table textures (`<repo>/.assets/skimage`); missing or
    /// `None` means procedural textures only.
    pub photo_dir: Option<PathBuf>,
    /// Low-texture world: every scene's table is plain (a near-uniform colour with faint,
    /// smooth shading, so few keypoints lie off the objects and hands) and the head never turns
    /// fast (40 % still, 60 % moderate). Off by default; the default world does not depend on it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub low_texture: bool,
    /// The egocentric world's behaviours ([`crate::ego::EgoBehaviour`]); `None` is the classic
    /// world (the default), which does not depend on this field. Set it with
    /// [`SynthConfig::with_world`] or property by property.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<EgoBehaviour>,
}

impl Default for SynthConfig {
    /// 100 clips of 40 frames, 320×180 at 30 fps, seed 0, default split mix, no photos,
    /// textured tables.
    fn default() -> Self {
        Self {
            clips: 100,
            seed: 0,
            width: 320,
            height: 180,
            fps: 30.0,
            frames: 40,
            split_mix: SplitMix::default(),
            photo_dir: None,
            low_texture: false,
            ego: None,
        }
    }
}

impl SynthConfig {
    /// Check the knobs; the error names the offending one.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Config(m));
        if self.width < 32 || self.height < 32 || self.width > 4096 || self.height > 4096 {
            return bad(format!(
                "size {}x{}: width and height must be in 32..=4096",
                self.width, self.height
            ));
        }
        if !self.fps.is_finite() || self.fps < 1.0 || self.fps > 240.0 {
            return bad(format!("fps {}: must be in 1..=240", self.fps));
        }
        if self.frames < 5 || self.frames > 1000 {
            return bad(format!("frames {}: must be in 5..=1000", self.frames));
        }
        if self.clips > 1_000_000 {
            return bad(format!("clips {}: at most 1000000", self.clips));
        }
        self.split_mix.validate().map_err(|e| SynthError::Config(format!("split mix: {e}")))?;
        match &self.ego {
            Some(ego) => ego.validate(),
            None => Ok(()),
        }
    }

    /// This config with the behaviours of `preset` (the classic world clears them).
    pub fn with_world(self, preset: WorldPreset) -> Self {
        Self { ego: preset.behaviour(), ..self }
    }

    /// The world this config describes: egocentric when any behaviours are set.
    pub fn world(&self) -> WorldPreset {
        if self.ego.is_some() {
            WorldPreset::Egocentric
        } else {
            WorldPreset::Classic
        }
    }

    /// Duration of one clip in seconds.
    pub fn clip_seconds(&self) -> f64 {
        self.frames as f64 / self.fps
    }
}

/// Parse a `WxH` size such as `320x180`.
pub fn parse_size(s: &str) -> Result<(u32, u32), SynthError> {
    let bad = || SynthError::Config(format!("--size {s:?}: expected WxH, e.g. 320x180"));
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    Ok((w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_size_and_mix() {
        assert_eq!(parse_size("320x180").unwrap(), (320, 180));
        assert!(parse_size("320").is_err());
        assert!(parse_size("ax180").is_err());
        let m = SplitMix::parse("7,1,1,1").unwrap();
        assert_eq!(m.weights(), [7.0, 1.0, 1.0, 1.0]);
        assert!(SplitMix::parse("1,1,1").is_err());
        assert!(SplitMix::parse("0,0,0,0").is_err());
        assert!(SplitMix::parse("1,-1,1,1").is_err());
    }

    #[test]
    fn validate_names_the_knob() {
        let mut c = SynthConfig { frames: 2, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().contains("frames"));
        c.frames = 40;
        c.fps = f64::NAN;
        assert!(c.validate().unwrap_err().to_string().contains("fps"));
        assert!(SynthConfig::default().validate().is_ok());
    }
}
