//! End-to-end tests across crates and processes; see `tests/tests/`.
