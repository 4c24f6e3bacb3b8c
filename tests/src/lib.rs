//! Shared helpers for Ganglion's end-to-end tests (the tests live in `tests/tests/`).
