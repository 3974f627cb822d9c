//! Same-host output slots: a shared-memory file the server writes step outputs into, so a
//! learner on the same host maps it once and reads every output in place.
//!
//! Over zenoh a 64-env `paper-sim` output is about 2 MB; a Python client must copy it out of
//! the received message (zenoh's Python `ZBytes` has no buffer protocol) and decode it again
//! each step. With slots the reply is a few bytes of JSON naming the slot, and the client's
//! numpy views of each slot are made once.
//!
//! File layout: a [`HEADER_BYTES`] header starting with the 16 random bytes of the token
//! (the client checks them against the token in the spec, which proves it mapped this
//! server's file and not a same-named one on another host), then `slots` slots of
//! `slot_bytes` each, page-aligned. Slot `k` holds the data section of the output of
//! steps `k, k + slots, ...` laid out as [`crate::wire::output_layout`] says. The file is
//! created with mode 0600 (same user only) and removed when the server stops; files left by
//! killed servers are removed by the next server that starts.

use std::fs::{self, OpenOptions};
use std::io::Read;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use corral_sim::output::StepOutput;

use crate::wire::{self, WireError};

/// Bytes before the first slot (the token, then padding to a page).
pub const HEADER_BYTES: usize = 4096;
/// Slots in the file: a reader may keep the previous output while the next one is written.
pub const SLOTS: usize = 2;
/// File name prefix in the shared-memory directory.
const PREFIX: &str = "corral-slots-";

/// The directory for slot files: `/dev/shm` where it exists (tmpfs), else the temp dir.
fn shm_dir() -> PathBuf {
    let dev = Path::new("/dev/shm");
    if dev.is_dir() {
        dev.to_path_buf()
    } else {
        std::env::temp_dir()
    }
}

/// A server's output slots (see the module docs).
pub struct OutputSlots {
    path: PathBuf,
    map: memmap2::MmapMut,
    token: [u8; 16],
    slot_bytes: usize,
    layout: serde_json::Value,
}

impl OutputSlots {
    /// Creates the slot file for outputs shaped like `out`.
    pub fn create(server: &str, out: &StepOutput) -> std::io::Result<OutputSlots> {
        let dir = shm_dir();
        remove_stale(&dir);
        let mut token = [0u8; 16];
        fs::File::open("/dev/urandom")?.read_exact(&mut token)?;
        let safe: String =
            server.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).take(32).collect();
        let path = dir.join(format!("{PREFIX}{}-{safe}-{}", std::process::id(), hex(&token[..4])));
        let (layout, len) = wire::output_layout(out);
        let slot_bytes = len.next_multiple_of(HEADER_BYTES).max(HEADER_BYTES);
        let file = OpenOptions::new().read(true).write(true).create_new(true).mode(0o600).open(&path)?;
        let mut map = memmap_file(&file, HEADER_BYTES + SLOTS * slot_bytes)?;
        map[..16].copy_from_slice(&token);
        Ok(OutputSlots { path, map, token, slot_bytes, layout })
    }

    /// The token (hex) that identifies this file; slot replies carry it too.
    pub fn token(&self) -> String {
        hex(&self.token)
    }

    /// What a client needs to map the slots, for the spec reply.
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "path": self.path.to_string_lossy(),
            "token": hex(&self.token),
            "header_bytes": HEADER_BYTES,
            "slots": SLOTS,
            "slot_bytes": self.slot_bytes,
            "layout": self.layout,
        })
    }

    /// Writes `out` (the output of batched step `step`) into its slot; returns the slot.
    pub fn write(&mut self, out: &StepOutput, step: u64) -> Result<usize, WireError> {
        let slot = (step % SLOTS as u64) as usize;
        let start = HEADER_BYTES + slot * self.slot_bytes;
        wire::write_output_data(out, &mut self.map[start..start + self.slot_bytes])?;
        Ok(slot)
    }
}

impl Drop for OutputSlots {
    fn drop(&mut self) {
        if let Err(e) = fs::remove_file(&self.path) {
            tracing::warn!("removing {}: {e}", self.path.display());
        }
    }
}

fn memmap_file(file: &fs::File, len: usize) -> std::io::Result<memmap2::MmapMut> {
    file.set_len(len as u64)?;
    // SAFETY: the file is ours (created exclusively, mode 0600) and is only written through
    // this mapping; readers in other processes map it read-only.
    unsafe { memmap2::MmapMut::map_mut(file) }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Removes slot files whose server process is gone (killed before it could clean up).
fn remove_stale(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(PREFIX)) else { continue };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else { continue };
        if !Path::new("/proc").join(pid.to_string()).exists() && Path::new("/proc/self").exists() {
            match fs::remove_file(entry.path()) {
                Ok(()) => tracing::info!("removed the stale slot file {}", entry.path().display()),
                Err(e) => tracing::debug!("stale slot file {}: {e}", entry.path().display()),
            }
        }
    }
}
