//! Output buffers of the server: a zenoh shared-memory pool (same-host peers read outputs in
//! place), with the heap as fallback.

use zenoh::bytes::ZBytes;
use zenoh::shm::{GarbageCollect, PosixShmProviderBackend, ShmProvider, ShmProviderBuilder, ZShmMut};
use zenoh::Wait;

/// Step outputs the shared-memory pool holds at once (replies and monitors still reading).
const SHM_OUTPUTS: usize = 8;
/// Largest shared-memory pool, in bytes.
const MAX_SHM_POOL_BYTES: usize = 1 << 30;

/// Where an encoded output lives: zenoh shared memory (same-host peers read it in place) or
/// the heap (the pool is full or shared memory is off).
pub enum OutBuf {
    /// In the shared-memory pool.
    Shm(ZShmMut),
    /// On the heap.
    Heap(Vec<u8>),
}

impl AsMut<[u8]> for OutBuf {
    fn as_mut(&mut self) -> &mut [u8] {
        match self {
            OutBuf::Shm(b) => b.as_mut(),
            OutBuf::Heap(v) => v.as_mut(),
        }
    }
}

impl From<OutBuf> for ZBytes {
    fn from(b: OutBuf) -> ZBytes {
        match b {
            OutBuf::Shm(b) => b.into(),
            OutBuf::Heap(v) => v.into(),
        }
    }
}

/// Allocates output buffers from a shared-memory pool, falling back to the heap.
pub struct Outputs {
    pool: Option<ShmProvider<PosixShmProviderBackend>>,
    /// The pool was full once (logged once).
    warned: bool,
}

impl Outputs {
    /// A pool for [`SHM_OUTPUTS`] outputs of `bytes` each, when shared memory is enabled.
    pub fn new(config: &zenoh::Config, bytes: usize) -> Outputs {
        let enabled = config.get_json("transport/shared_memory/enabled").map(|v| v != "false").unwrap_or(true);
        if !enabled {
            return Outputs { pool: None, warned: false };
        }
        let size = (bytes * SHM_OUTPUTS).clamp(1 << 20, MAX_SHM_POOL_BYTES);
        let pool = match ShmProviderBuilder::default_backend(size).wait() {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!("no shared-memory pool of {size} bytes ({e}); outputs go over the links");
                None
            }
        };
        Outputs { pool, warned: false }
    }

    /// Whether outputs go to a shared-memory pool (shared memory is on and the pool exists).
    pub fn shared(&self) -> bool {
        self.pool.is_some()
    }

    /// A buffer of `len` bytes: from the pool while it has room, else from the heap.
    pub fn alloc(&mut self, len: usize) -> OutBuf {
        if let Some(pool) = &self.pool {
            match pool.alloc(len).with_policy::<GarbageCollect>().wait() {
                Ok(b) => return OutBuf::Shm(b),
                Err(e) if !self.warned => {
                    self.warned = true;
                    tracing::warn!("shared-memory pool exhausted ({e:?}); this output goes over the heap");
                }
                Err(_) => {}
            }
        }
        OutBuf::Heap(vec![0; len])
    }
}
