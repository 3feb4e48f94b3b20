//! Random bearer secrets (session ids, API and agent tokens) and the SHA-256 that is all the
//! database ever stores of them. 256 bits from the OS generator, URL-safe base64.

use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use rand::TryRngCore;
use rand::rngs::OsRng;
use sha2::{Digest, Sha256};

/// A fresh secret: `prefix` followed by 43 URL-safe characters (32 random bytes).
pub fn generate(prefix: &str) -> anyhow::Result<String> {
    let mut bytes = [0u8; 32];
    OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| anyhow::anyhow!("OS random generator failed: {e}"))?;
    Ok(format!("{prefix}{}", URL_SAFE_NO_PAD.encode(bytes)))
}

/// SHA-256 of a secret, as stored. A fast hash suffices: the secrets carry 256 bits of entropy.
pub fn hash(secret: &str) -> Vec<u8> {
    Sha256::digest(secret.as_bytes()).to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn secrets_are_distinct_prefixed_and_hash_stably() {
        let a = generate("tdm_x_").expect("rng");
        let b = generate("tdm_x_").expect("rng");
        assert_ne!(a, b);
        assert!(a.starts_with("tdm_x_"));
        assert_eq!(a.len(), "tdm_x_".len() + 43);
        assert_eq!(hash(&a), hash(&a));
        assert_ne!(hash(&a), hash(&b));
        assert_eq!(hash(&a).len(), 32);
    }
}
