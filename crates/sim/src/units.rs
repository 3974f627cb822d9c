//! Unit formatting shared by messages (a leaf module: it imports nothing of the crate).

/// `bytes` as a short decimal figure (`73.3 GB`, `512.0 MB`, `12 kB`).
pub fn human_bytes(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.0} kB", b / 1e3)
    } else {
        format!("{bytes} B")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn human_bytes_picks_a_unit() {
        assert_eq!(human_bytes(73_280_000_000), "73.3 GB");
        assert_eq!(human_bytes(512_000_000), "512.0 MB");
        assert_eq!(human_bytes(12_345), "12 kB");
        assert_eq!(human_bytes(7), "7 B");
    }
}
