//! argon2id password hashing. Production parameters are at least OWASP's minimum (19 MiB,
//! 2 iterations, 1 lane); a cheaper set exists only under the name
//! [`HashParams::insecure_fast_for_tests`]. Hashing and verification run on the blocking
//! pool so they never stall the async runtime. Each hash holds `memory_kib` of memory, so
//! sign-in verifies through a [`HashLimit`]: at most its number of hashes run at once, and a
//! request waits for a slot only up to its queue wait.

use argon2::password_hash::{
    self, Output, PasswordHash, PasswordHasher, PasswordVerifier, SaltString,
};
use argon2::{Algorithm, Argon2, Block, Params, Version};
use rand::TryRngCore;
use rand::rngs::OsRng;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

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

/// A PHC string with `params` that matches no password: verifying against it costs what
/// verifying against a real hash with those parameters costs (unknown accounts take the same
/// path as known ones).
pub fn dummy_phc(params: HashParams) -> String {
    // 16 zero bytes of salt and 32 of hash, base64 without padding.
    format!(
        "$argon2id$v=19$m={},t={},p={}${}${}",
        params.memory_kib,
        params.iterations,
        params.lanes,
        "A".repeat(22),
        "A".repeat(43)
    )
}

/// The bound on concurrent sign-in hashes (clones share the slots): `permits` hashes at
/// once, a caller waits at most `queue_wait` for a slot. Each slot's argon2 working memory is
/// kept and reused ([`Memories`]), so sign-ins hold at most `permits` × m_cost of it, however
/// many arrive: freeing and reallocating 19 MiB per hash on the blocking threads let glibc keep
/// a copy per thread arena (2.79 GB after 64 concurrent sign-ins, issue 12).
#[derive(Debug, Clone)]
pub struct HashLimit {
    slots: Arc<Semaphore>,
    memories: Arc<Memories>,
    permits: usize,
    queue_wait: Duration,
}

/// The argon2 working memories of the slots: at most one per permit is ever allocated (a slot
/// takes one while it hashes and puts it back).
#[derive(Debug, Default)]
pub struct Memories(Mutex<Vec<Vec<Block>>>);

impl Memories {
    fn take(&self) -> Vec<Block> {
        // A poisoned lock only means a hash panicked with a buffer out; the pool is still valid.
        let mut pool = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        pool.pop().unwrap_or_default()
    }

    fn put(&self, memory: Vec<Block>) {
        let mut pool = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        pool.push(memory);
    }
}

impl HashLimit {
    /// How long a sign-in waits for a hashing slot by default.
    pub const DEFAULT_QUEUE_WAIT: Duration = Duration::from_secs(5);

    /// `permits` (at least 1) concurrent hashes, waiting at most `queue_wait` for a slot.
    pub fn new(permits: usize, queue_wait: Duration) -> Self {
        let permits = permits.max(1);
        Self {
            slots: Arc::new(Semaphore::new(permits)),
            memories: Arc::default(),
            permits,
            queue_wait,
        }
    }

    /// One hash per CPU ([`std::thread::available_parallelism`]), 5 s queue wait.
    pub fn for_this_machine() -> Self {
        let cpus = std::thread::available_parallelism().map_or(1, usize::from);
        Self::new(cpus, Self::DEFAULT_QUEUE_WAIT)
    }

    pub fn permits(&self) -> usize {
        self.permits
    }

    pub fn queue_wait(&self) -> Duration {
        self.queue_wait
    }

    /// A slot, or `None` when none freed up within the queue wait.
    async fn acquire(&self) -> Option<OwnedSemaphorePermit> {
        tokio::time::timeout(self.queue_wait, self.slots.clone().acquire_owned())
            .await
            .ok()?
            .ok()
    }
}

/// [`verify`] within `limit`: `Ok(None)` when no hashing slot freed up in time. The slot (and
/// its working memory) is held by the blocking task itself, so a cancelled request (client
/// gone, request timeout) keeps it until the hash really ends.
pub async fn verify_limited(
    limit: &HashLimit,
    password: String,
    phc: String,
) -> anyhow::Result<Option<bool>> {
    let Some(permit) = limit.acquire().await else {
        return Ok(None);
    };
    let memories = limit.memories.clone();
    tokio::task::spawn_blocking(move || {
        let mut memory = memories.take();
        let ok = verify_in(&password, &phc, &mut memory);
        memories.put(memory);
        drop(permit);
        ok.map(Some)
    })
    .await?
}

/// [`PasswordVerifier::verify_password`] of argon2, computed in `memory` (resized to the
/// stored parameters' block count, reused): the same PHC parsing, salt decoding and
/// constant-time comparison of the output.
fn verify_in(password: &str, phc: &str, memory: &mut Vec<Block>) -> anyhow::Result<bool> {
    let unreadable = |e: password_hash::Error| anyhow::anyhow!("stored hash unreadable: {e}");
    let parsed = PasswordHash::new(phc).map_err(unreadable)?;
    let algorithm = Algorithm::try_from(parsed.algorithm).map_err(unreadable)?;
    let version = parsed
        .version
        .map(Version::try_from)
        .transpose()
        .map_err(|e| anyhow::anyhow!("stored hash unreadable: {e}"))?
        .unwrap_or_default();
    let params = Params::try_from(&parsed).map_err(unreadable)?;
    let (Some(salt), Some(expected)) = (parsed.salt, parsed.hash) else {
        anyhow::bail!("stored hash unreadable: no salt or no hash");
    };
    let mut salt_buf = [0u8; 64];
    let salt = salt.decode_b64(&mut salt_buf).map_err(unreadable)?;
    memory.resize(params.block_count(), Block::default());
    let argon2 = Argon2::new(algorithm, version, params);
    let computed = Output::init_with(expected.len(), |out| {
        argon2
            .hash_password_into_with_memory(password.as_bytes(), salt, out, &mut memory[..])
            .map_err(|_| password_hash::Error::Crypto)
    })
    .map_err(unreadable)?;
    // `Output`'s equality is constant-time (`subtle`).
    Ok(computed == expected)
}

fn verify_blocking(password: &str, phc: &str) -> anyhow::Result<bool> {
    let parsed =
        PasswordHash::new(phc).map_err(|e| anyhow::anyhow!("stored hash unreadable: {e}"))?;
    Ok(Argon2::default()
        .verify_password(password.as_bytes(), &parsed)
        .is_ok())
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
    tokio::task::spawn_blocking(move || verify_blocking(&password, &phc)).await?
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

    #[tokio::test]
    async fn the_pooled_verifier_agrees_with_argon2s_and_reuses_one_memory_per_slot() {
        let limit = HashLimit::new(1, Duration::from_secs(5));
        for params in [
            HashParams::insecure_fast_for_tests(),
            HashParams::production(),
        ] {
            let phc = hash_blocking("s3cret pass", params).expect("hashes");
            for (guess, right) in [("s3cret pass", true), ("s3cret pasS", false), ("", false)] {
                assert_eq!(
                    verify_blocking(guess, &phc).expect("argon2 verifies"),
                    right
                );
                let pooled = verify_limited(&limit, guess.into(), phc.clone()).await;
                assert_eq!(
                    pooled.expect("verifies"),
                    Some(right),
                    "{guess:?} {params:?}"
                );
            }
        }
        let pool = limit.memories.0.lock().expect("pool");
        assert_eq!(pool.len(), 1, "one slot, one working memory");
        assert_eq!(
            pool[0].len(),
            19_456,
            "sized for the largest m_cost seen (KiB blocks)"
        );
    }

    #[tokio::test]
    async fn dummy_hash_parses_matches_nothing_and_limit_refuses_when_full() {
        let params = HashParams::insecure_fast_for_tests();
        let limit = HashLimit::new(1, Duration::from_millis(50));
        let dummy = dummy_phc(params);
        assert_eq!(
            verify_limited(&limit, "anything at all".into(), dummy.clone())
                .await
                .expect("verifies"),
            Some(false)
        );
        let held = limit.acquire().await.expect("free slot");
        assert_eq!(
            verify_limited(&limit, "anything at all".into(), dummy)
                .await
                .expect("no error"),
            None
        );
        drop(held);
    }
}
