//! Integration tests: one binary, one module per area.

mod common;

mod bad_input;
mod cli;
mod crash;
mod external;
mod incremental;
mod store;
