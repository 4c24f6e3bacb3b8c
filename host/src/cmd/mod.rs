//! One module per CLI command: each has an `Args` (clap) and a `run`.
