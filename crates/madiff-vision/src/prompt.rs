//! Text prompts for ONNX models that take text (a user's own GLIP or GroundingDINO export): the
//! prompt ("hand", or a verb prompt such as "hand, which is cutting") tokenised with the
//! `tokenizers` crate from a `tokenizer.json`, as `input_ids` and `attention_mask`.

use crate::{Result, VisionError};
use std::path::Path;

/// A tokenised prompt: token ids and the attention mask (all ones), as int64 model inputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Prompt {
    /// Token ids, special tokens included where the tokenizer adds them.
    pub ids: Vec<i64>,
    /// 1 for every token.
    pub mask: Vec<i64>,
}

/// Tokenises `text` with the tokenizer in `tokenizer` (a `tokenizer.json`).
pub fn encode(tokenizer: &Path, text: &str) -> Result<Prompt> {
    let bad = |m: String| VisionError::Interface {
        path: tokenizer.to_path_buf(),
        field: "tokenizer".into(),
        message: m,
    };
    if !tokenizer.is_file() {
        return Err(bad("no such file".into()));
    }
    let tok = tokenizers::Tokenizer::from_file(tokenizer).map_err(|e| bad(format!("unreadable: {e}")))?;
    let enc = tok.encode(text, true).map_err(|e| bad(format!("cannot encode {text:?}: {e}")))?;
    if enc.get_ids().is_empty() {
        return Err(bad(format!("the prompt {text:?} gives no tokens")));
    }
    Ok(Prompt {
        ids: enc.get_ids().iter().map(|&i| i as i64).collect(),
        mask: enc.get_attention_mask().iter().map(|&m| m as i64).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/prompted_tokenizer.json")
    }

    #[test]
    fn prompts_become_ids_and_masks() {
        let p = encode(&fixture(), "Hand, which is cutting").unwrap();
        // Lower-cased words of the fixture's vocabulary: hand , which is cutting.
        assert_eq!(p.ids, [2, 3, 4, 5, 6]);
        assert_eq!(p.mask, [1; 5]);
        assert_eq!(encode(&fixture(), "hand").unwrap().ids, [2]);
        // An unknown word is the unknown token.
        assert_eq!(encode(&fixture(), "hand grasping").unwrap().ids, [2, 0]);
    }

    #[test]
    fn bad_tokenizers_and_empty_prompts_are_named() {
        let e = encode(Path::new("/no/tokenizer.json"), "hand").unwrap_err().to_string();
        assert!(e.contains("/no/tokenizer.json") && e.contains("no such file"), "{e}");
        let dir = std::env::temp_dir().join(format!("madiff-prompt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let broken = dir.join("tokenizer.json");
        std::fs::write(&broken, "{\"model\": 3}").unwrap();
        assert!(encode(&broken, "hand").unwrap_err().to_string().contains("unreadable"));
        assert!(encode(&fixture(), "").unwrap_err().to_string().contains("no tokens"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
