//! The host half of the QEMU cross-check: run the reference ticks of both robots on the host
//! build of the control core and print the same line the `qemu-mps2` image prints in its
//! `ticks` mode. `.ci/boards` compares the two.
//!
//!     cargo run -p ganglion-firmware --example tick_checksum --release -- 500

use ganglion_firmware::nn::quant::reference_blobs;
use ganglion_firmware::nn::PolicyBank;
use ganglion_firmware::node::script::{reference_config, run_ticks};
use ganglion_firmware::node::Node;
use ganglion_protocol::robot::RobotKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let ticks: u32 = std::env::args().nth(1).map_or(Ok(500), |s| s.parse())?;
    let json = ganglion_data::read_to_string("deep-sea-snake/converted/model-50000.weights.json")?;
    let (hex, snake) = reference_blobs(&json).map_err(|e| e.0)?;
    let mut line = String::new();
    for (kind, name, blob) in [
        (RobotKind::Hexapod, "hexapod", &hex),
        (RobotKind::Snake, "snake", &snake),
    ] {
        let mut a = Box::new(PolicyBank::new());
        let mut b = Box::new(PolicyBank::new());
        a.load_from(blob).map_err(|e| format!("{e:?}"))?;
        let mut node = Node::new(reference_config(kind), &mut a, &mut b);
        let (sum, st) = run_ticks(&mut node, ticks);
        line += &format!("{name} ticks={} checksum={:#010x} ", st.ticks, sum.0);
    }
    println!("{}", line.trim_end());
    Ok(())
}
