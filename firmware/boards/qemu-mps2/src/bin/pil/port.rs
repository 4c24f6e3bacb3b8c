//! The CAN controller of the emulated board: SLCAN lines (`ganglion_protocol::slcan`) on
//! UART0 or in Ethernet frames (`crate::eth`), with a software transmit queue in front.
//!
//! The image listens on both links and answers on the one the host speaks on first (`slcand`
//! and `ganglion pil --link uart` on the UART; `ganglion pil`'s default on Ethernet); until
//! then what the node sends goes to the UART, as a USB-CAN adapter's serial side would, so a
//! host that only listens at first still hears the node. Our Ethernet host speaks before the
//! image's loop sends anything. On Ethernet the queue goes out a frame at a
//! time: when a frame's worth is queued, and whenever the image waits or drains.
//!
//! On a bus (`ganglion pil`'s bridge or Linux's `slcand`) the port behaves like a USB-CAN
//! adapter's serial side: it acknowledges the adapter commands (`S8`, `O`, `C`, ... with CR;
//! `V` and `N` with a version and a serial number) and a full transmit queue drops the frame
//! (counted), as the STM32's FDCAN queue does. In lockstep the queue never drops: the host
//! waits for every frame of a poll before the simulator goes on, so the port waits for the
//! UART instead.

use crate::eth::Eth;
use crate::uart::Uart;
use ganglion_firmware::board::{CanDriver, RecvError, SendError};
use ganglion_protocol::ether::MAX_PAYLOAD;
use ganglion_protocol::frame::Frame;
use ganglion_protocol::slcan::{self, Decoder, Line, CR, MAX_LINE};

/// Transmit queue, bytes: a hexapod tick's commands, telemetry and heartbeat are about
/// 3 kB of SLCAN text (measured by the bridge), so two ticks fit.
const TX_BYTES: usize = 8192;

/// Which link the host spoke on.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Which {
    /// UART0.
    Uart,
    /// The Ethernet controller.
    Eth,
}

/// The two links to the host, and the one in use.
pub struct Link {
    uart: Uart,
    eth: Option<Eth>,
    on: Option<Which>,
}

impl Link {
    /// Both links; none chosen yet.
    pub fn new(uart: Uart, eth: Option<Eth>) -> Link {
        Link {
            uart,
            eth,
            on: None,
        }
    }

    /// The link in use, once the host spoke.
    pub fn on(&self) -> Option<Which> {
        self.on
    }

    /// The Ethernet controller, when there is one.
    pub fn eth(&self) -> Option<&Eth> {
        self.eth.as_ref()
    }

    fn try_read(&mut self) -> Option<u8> {
        match self.on {
            Some(Which::Uart) => self.uart.try_read(),
            Some(Which::Eth) => self.eth.as_mut()?.try_read(),
            None => {
                if let Some(b) = self.uart.try_read() {
                    self.on = Some(Which::Uart);
                    return Some(b);
                }
                let b = self.eth.as_mut()?.try_read()?;
                self.on = Some(Which::Eth);
                Some(b)
            }
        }
    }

    fn has_input(&self) -> bool {
        let eth = || self.eth.as_ref().is_some_and(Eth::has_input);
        match self.on {
            Some(Which::Uart) => self.uart.has_input(),
            Some(Which::Eth) => eth(),
            None => self.uart.has_input() || eth(),
        }
    }

    /// Move queued bytes out while the link takes them. On Ethernet a frame leaves when a
    /// full one is queued, or with whatever is queued when `all`.
    fn send_from<const N: usize>(&mut self, tx: &mut heapless::Deque<u8, N>, all: bool) {
        match self.on {
            None | Some(Which::Uart) => {
                while let Some(&b) = tx.front() {
                    if !self.uart.try_write(b) {
                        break;
                    }
                    tx.pop_front();
                }
            }
            Some(Which::Eth) => {
                let Some(eth) = self.eth.as_mut() else {
                    return;
                };
                while tx.len() >= MAX_PAYLOAD || (all && !tx.is_empty()) {
                    let mut buf = [0u8; MAX_PAYLOAD];
                    let n = tx.len().min(MAX_PAYLOAD);
                    for (d, s) in buf.iter_mut().zip(tx.iter()) {
                        *d = *s;
                    }
                    if !eth.try_send(buf.get(..n).unwrap_or(&[])) {
                        break;
                    }
                    for _ in 0..n {
                        tx.pop_front();
                    }
                }
                if all {
                    eth.ack_if_due();
                }
            }
        }
    }
}

/// SLCAN on the host's link.
pub struct SlcanPort {
    link: Link,
    decoder: Decoder,
    tx: heapless::Deque<u8, TX_BYTES>,
    /// Lockstep: wait for room instead of dropping.
    blocking: bool,
    /// Lines that were not frames or commands (garbled, too long).
    pub bad_lines: u32,
    /// Lockstep lines the host sent while the image was not in lockstep (ignored).
    pub stray_lockstep: u32,
    /// On its own loop: the host asked for the counters (`?`), so they follow every tick.
    pub counters_wanted: bool,
    /// A `?` not answered yet.
    pub counters_due: bool,
}

impl SlcanPort {
    /// The port on `link`; `blocking` for lockstep.
    pub fn new(link: Link, blocking: bool) -> SlcanPort {
        SlcanPort {
            link,
            decoder: Decoder::new(),
            tx: heapless::Deque::new(),
            blocking,
            bad_lines: 0,
            stray_lockstep: 0,
            counters_wanted: false,
            counters_due: false,
        }
    }

    /// The host's link.
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Move queued bytes out while the link takes them, the last partial Ethernet frame
    /// included (the loop calls this whenever it waits).
    pub fn pump(&mut self) {
        self.link.send_from(&mut self.tx, true);
    }

    /// Has the host sent anything not yet read?
    pub fn has_input(&mut self) -> bool {
        self.link.has_input()
    }

    /// Pump until everything queued is out.
    pub fn drain(&mut self) {
        while !self.tx.is_empty() {
            self.pump();
        }
    }

    /// Queue raw line bytes (`false`: no room and not blocking; nothing queued).
    fn queue(&mut self, bytes: &[u8]) -> bool {
        if TX_BYTES - self.tx.len() < bytes.len() {
            if !self.blocking {
                self.pump();
                if TX_BYTES - self.tx.len() < bytes.len() {
                    return false;
                }
            }
            while TX_BYTES - self.tx.len() < bytes.len() {
                self.pump();
            }
        }
        for &b in bytes {
            let _ = self.tx.push_back(b);
        }
        // Whole Ethernet frames only: the rest goes with the next wait or drain.
        self.link.send_from(&mut self.tx, false);
        true
    }

    /// Queue the lockstep poll's answer.
    pub fn send_polled(&mut self, counts: u32, ticks: u32, deadline_ns: Option<u64>) {
        let mut b = [0u8; MAX_LINE];
        if let Ok(n) = slcan::encode_polled(counts, ticks, deadline_ns, &mut b) {
            self.queue(b.get(..n).unwrap_or(&[]));
        }
    }

    /// Queue the lockstep counters answer.
    pub fn send_counters(&mut self, values: &[u32]) {
        let mut b = [0u8; MAX_LINE];
        if let Ok(n) = slcan::encode_counters(values, &mut b) {
            self.queue(b.get(..n).unwrap_or(&[]));
        }
    }

    /// Answer an adapter command as a Lawicel adapter does.
    fn answer(&mut self, cmd: &slcan::Command) {
        match cmd.letter() {
            // Version (hardware 1.0, software 1.0) and serial number.
            b'V' => {
                self.queue(b"V1010\r");
            }
            b'N' => {
                self.queue(b"NGNGL\r");
            }
            // Status flags: none set.
            b'F' => {
                self.queue(b"F00\r");
            }
            // Open, close, bit rate, timestamps, filters, listen-only, auto-poll: accepted
            // (the emulated bus has no bit rate; frames flow whenever the image runs).
            b'O' | b'C' | b'S' | b's' | b'Z' | b'M' | b'm' | b'L' | b'X' | b'Q' | b'W' => {
                self.queue(&[CR]);
            }
            _ => {
                self.queue(&[slcan::BELL]);
            }
        }
    }

    /// The next whole line from the host, if its bytes are in (commands are answered here
    /// and also returned).
    pub fn poll_line(&mut self) -> Option<Result<Line, RecvError>> {
        while let Some(b) = self.link.try_read() {
            match self.decoder.push(b) {
                None => {}
                Some(Ok(Line::Command(c))) => {
                    self.answer(&c);
                    return Some(Ok(Line::Command(c)));
                }
                Some(Ok(line)) => return Some(Ok(line)),
                Some(Err(_)) => {
                    self.bad_lines = self.bad_lines.wrapping_add(1);
                    return Some(Err(RecvError));
                }
            }
        }
        None
    }

    /// Wait for the next whole line (lockstep).
    pub fn next_line(&mut self) -> Result<Line, RecvError> {
        loop {
            if let Some(l) = self.poll_line() {
                return l;
            }
            self.pump();
            // QEMU runs WFE as a yield of the emulated CPU: its I/O thread then delivers the
            // next byte at once instead of after the CPU's time slice.
            cortex_m::asm::wfe();
        }
    }
}

impl CanDriver for SlcanPort {
    fn try_send(&mut self, frame: &Frame) -> Result<(), SendError> {
        let mut b = [0u8; MAX_LINE];
        let n = slcan::encode(frame, &mut b).map_err(|_| SendError::Unsendable)?;
        if self.queue(b.get(..n).unwrap_or(&[])) {
            Ok(())
        } else {
            Err(SendError::Full)
        }
    }

    fn try_recv(&mut self) -> Option<Result<Frame, RecvError>> {
        loop {
            match self.poll_line()? {
                Ok(Line::Frame { frame, .. }) => return Some(Ok(frame)),
                // Remote frames, acks and adapter commands are not frames for the node.
                Ok(Line::Remote { .. } | Line::Ack | Line::Refused | Line::Command(_)) => {}
                // On its own loop the counters go out after each tick from then on (the loop
                // answers: `Board::after_service`), so a rig can follow the node.
                Ok(Line::CountersPlease) => {
                    self.counters_wanted = true;
                    self.counters_due = true;
                }
                Ok(Line::Time(_) | Line::Poll | Line::Polled { .. } | Line::Counters { .. }) => {
                    self.stray_lockstep = self.stray_lockstep.wrapping_add(1);
                }
                Err(e) => return Some(Err(e)),
            }
        }
    }
}
