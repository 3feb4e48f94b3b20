//! argon2id password hashing. Production parameters are at least OWASP's minimum (19 MiB,
//! 2 iterations, 1 lane); a cheaper set exists only under the name
//! [`HashParams::insecure_fast_for_tests`]. Hashing and verification run on the blocking
//! pool so they never stall the async runtime.

use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::{Algorithm, Argon2, Params, Version};
use rand::TryRngCore;
use rand::rngs::OsRng;

/// argon2id cost parameters for new hashes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HashParams {
    pub memory_kib: u32,
    pub iterations: u32,
    pub lanes: u32,
}

/// The smallest memory cost accepted in production (19 MiB).
pub const MIN_MEMORY_KIB: u32 = 19 * 1024;
/// The smallest iteration count accepted in production.
pub const MIN_ITERATIONS: u32 = 2;

impl HashParams {
    /// 19 MiB, t = 2, p = 1.
    pub const fn production() -> Self {
        Self {
            memory_kib: MIN_MEMORY_KIB,
            iterations: MIN_ITERATIONS,
            lanes: 1,
        }
    }

    /// Cheap parameters so test suites stay fast. Never use for real accounts.
    pub const fn insecure_fast_for_tests() -> Self {
        Self {
            memory_kib: 256,
            iterations: 1,
            lanes: 1,
        }
    }

    /// Whether these meet the production minimum.
    pub fn is_production_strength(&self) -> bool {
        self.memory_kib >= MIN_MEMORY_KIB && self.iterations >= MIN_ITERATIONS
    }

    fn argon2(&self) -> anyhow::Result<Argon2<'static>> {
        let params = Params::new(self.memory_kib, self.iterations, self.lanes, None)
            .map_err(|e| anyhow::anyhow!("bad argon2 parameters: {e}"))?;
        Ok(Argon2::new(Algorithm::Argon2id, Version::V0x13, params))
    }
}

/// Hash `password` (PHC string with salt and parameters) on the blocking pool.
pub async fn hash(password: String, params: HashParams) -> anyhow::Result<String> {
    tokio::task::spawn_blocking(move || hash_blocking(&password, params)).await?
}

/// Hash `password` on this thread (for the admin CLI and the blocking pool).
pub fn hash_blocking(password: &str, params: HashParams) -> anyhow::Result<String> {
    let mut salt = [0u8; 16];
    OsRng
        .try_fill_bytes(&mut salt)
        .map_err(|e| anyhow::anyhow!("OS random generator failed: {e}"))?;
    let salt = SaltString::encode_b64(&salt).map_err(|e| anyhow::anyhow!("salt: {e}"))?;
    let phc = params
        .argon2()?
        .hash_password(password.as_bytes(), &salt)
        .map_err(|e| anyhow::anyhow!("argon2 failed: {e}"))?;
    Ok(phc.to_string())
}

/// Whether `password` matches the PHC string `phc` (using the parameters stored in it).
pub async fn verify(password: String, phc: String) -> anyhow::Result<bool> {
    tokio::task::spawn_blocking(move || {
        let parsed =
            PasswordHash::new(&phc).map_err(|e| anyhow::anyhow!("stored hash unreadable: {e}"))?;
        Ok(Argon2::default()
            .verify_password(password.as_bytes(), &parsed)
            .is_ok())
    })
    .await?
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn production_hash_records_argon2id_at_required_strength() {
        let phc = hash_blocking("correct horse", HashParams::production()).expect("hashes");
        assert!(phc.starts_with("$argon2id$v=19$m=19456,t=2,p=1$"), "{phc}");
        assert!(HashParams::production().is_production_strength());
        assert!(!HashParams::insecure_fast_for_tests().is_production_strength());
    }

    #[tokio::test]
    async fn verify_accepts_only_the_password() {
        let phc = hash("s3cret pass".into(), HashParams::insecure_fast_for_tests())
            .await
            .expect("hashes");
        assert!(
            verify("s3cret pass".into(), phc.clone())
                .await
                .expect("verifies")
        );
        assert!(!verify("s3cret pasS".into(), phc).await.expect("verifies"));
    }
}
