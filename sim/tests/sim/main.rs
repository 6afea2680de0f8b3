//! The emulator's integration tests, one binary (`no_alloc` stays apart: it installs a counting
//! global allocator). `cargo test -p flextrack-sim --test sim clip::` runs one module.

mod clip;
mod emulator;
mod follow;
mod motion;
