//! The bus options every bus-using command takes (`--bus`, `--candump`, `--faults`), opened
//! through `ganglion-bus`'s factory.

use std::path::PathBuf;

use anyhow::Context;
use ganglion_bus::{BusSpec, FaultSpec, OpenBus};

/// The `--bus`, `--candump` and `--faults` options, flattened into each command's arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct BusArgs {
    /// `mem` for an in-memory bus inside this process (`mem-fd`: CAN FD, 1/5 Mbit/s), or a
    /// SocketCAN interface (`can0`, `vcan0`).
    #[arg(long, default_value = "mem")]
    pub bus: String,
    /// Write a can-utils (`candump -L`) log of the bus traffic to this file.
    #[arg(long)]
    pub candump: Option<PathBuf>,
    /// Faults on every endpoint this command opens, e.g.
    /// `loss=0.05,flip=0.01,busoff=2s+100ms,latency=1ms,silent=3+5` (keys: loss, flip, dup,
    /// delay=P@T, reorder, latency, tx-loss, busoff=START+LEN, silent=ID+ID).
    #[arg(long, value_parser = parse_faults)]
    pub faults: Option<FaultSpec>,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 0)]
    pub fault_seed: u64,
}

/// `--faults` for clap: the spec, or its error message.
pub(crate) fn parse_faults(s: &str) -> Result<FaultSpec, String> {
    s.parse::<FaultSpec>().map_err(|e| e.to_string())
}

impl BusArgs {
    /// `--bus mem` with no log and no faults.
    pub fn mem() -> BusArgs {
        BusArgs {
            bus: "mem".into(),
            candump: None,
            faults: None,
            fault_seed: 0,
        }
    }

    /// What `--bus` names.
    pub fn spec(&self) -> BusSpec {
        BusSpec::parse(&self.bus)
    }

    /// Open what the options name.
    pub fn open(&self) -> anyhow::Result<OpenBus> {
        OpenBus::open_with(
            &self.spec(),
            self.candump.as_deref(),
            self.faults.clone().unwrap_or_default(),
            self.fault_seed,
        )
        .with_context(|| format!("open bus `{}`", self.bus))
    }
}
