//! The server's integration tests, in one test binary: every test binary links zenoh with
//! thin LTO (minutes each on two cores), so the lease, serve and sizes tests share one.

mod common;
mod lease;
mod serve;
mod sizes;
