//! The zenoh side the serving subcommands share: their network arguments, the session config
//! those build, and the key space, every key under [`KEY_PREFIX`]`/<id>/` built here.

use std::path::PathBuf;

/// Root of Corral's zenoh key space; its version changes with the wire format.
pub const KEY_PREFIX: &str = "corral/v1";
/// Zenoh endpoint the server listens on by default (loopback only).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7450";
/// Receive buffer per zenoh link in the default config, in bytes.
pub const RX_BUFFER_BYTES: usize = 16 << 20;

/// The key of server (or deployment) `id`: `corral/v1/<id>`, also its liveliness token.
pub fn server_key(id: &str) -> String {
    format!("{KEY_PREFIX}/{id}")
}

/// A key under server `id`: `corral/v1/<id>/<path>` (`path` e.g. `spec`, `errors/<client>`).
pub fn key(id: &str, path: &str) -> String {
    format!("{KEY_PREFIX}/{id}/{path}")
}

/// Network settings shared by the serving subcommands.
#[derive(clap::Args, Debug, Clone)]
pub struct ZenohArgs {
    /// Zenoh JSON5 config file; replaces the safe defaults (loopback only, no multicast scouting).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint(s) to listen on when no config file is given.
    #[arg(long, default_value = DEFAULT_LISTEN)]
    pub listen: Vec<String>,
    /// Endpoint(s) to connect to (e.g. a zenohd router) when no config file is given.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Send every byte over the links, never through shared memory or output slots (also
    /// over a config file's `transport/shared_memory/enabled`).
    #[arg(long)]
    pub no_shm: bool,
}

impl ZenohArgs {
    /// The zenoh config: the file if given, else peer mode on the listen endpoints,
    /// multicast scouting off.
    pub fn config(&self) -> anyhow::Result<zenoh::Config> {
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| anyhow::anyhow!("zenoh config `{k}` = {v}: {e}"))
        };
        if let Some(path) = &self.zenoh_config {
            let mut c = zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("zenoh config {}: {e}", path.display()))?;
            if self.no_shm {
                set(&mut c, "transport/shared_memory/enabled", "false".into())?;
            }
            return Ok(c);
        }
        let mut c = zenoh::Config::default();
        set(&mut c, "mode", "\"peer\"".into())?;
        set(&mut c, "listen/endpoints", serde_json::to_string(&self.listen)?)?;
        set(&mut c, "connect/endpoints", serde_json::to_string(&self.connect)?)?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "true".into())?;
        // PERF: step outputs are megabytes; a large receive buffer cuts the syscalls per message.
        set(&mut c, "transport/link/rx/buffer_size", RX_BUFFER_BYTES.to_string())?;
        // NOTE: zenoh only uses shared memory with peers on the same host; others get bytes.
        set(&mut c, "transport/shared_memory/enabled", (!self.no_shm).to_string())?;
        Ok(c)
    }
}
