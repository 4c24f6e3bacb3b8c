//! Two weight banks on the controller: a transfer cut at any point, an ABORT, a new BEGIN or
//! a reset never touches the live bank; a commit swaps at the node's tick boundary.

use ganglion_protocol::crc::transfer_crc as crc32;
use ganglion_protocol::frame::Frame;
use ganglion_protocol::msg::{ArchDescriptor, HostMsg, PolicyInfo, UploadState};
use ganglion_protocol::transfer::FrameKind;
use ganglion_protocol::upload::{
    Received, ReceiverConfig, SenderConfig, UploadEvent, UploadReceiver, UploadSender,
};

const ARCH: ArchDescriptor = ArchDescriptor {
    hash: 9,
    layers: 2,
    inputs: 7,
    outputs: 9,
};

/// The controller's side as a firmware node would hold it.
struct Node {
    banks: [Vec<u8>; 2],
    live: usize,
    live_info: Option<PolicyInfo>,
    rx: UploadReceiver,
    pending_swap: Option<PolicyInfo>,
}

impl Node {
    fn new(initial: &[u8]) -> Node {
        let mut banks = [vec![0u8; 64 * 1024], vec![0u8; 64 * 1024]];
        banks[0][..initial.len()].copy_from_slice(initial);
        let info = PolicyInfo {
            policy_id: 1,
            version: 1,
            length: initial.len() as u32,
            crc32: crc32(initial),
        };
        let mut rx = UploadReceiver::new(ReceiverConfig::new(0, FrameKind::Classic));
        rx.set_active(Some(info));
        Node {
            banks,
            live: 0,
            live_info: Some(info),
            rx,
            pending_swap: None,
        }
    }
    fn live_blob(&self) -> &[u8] {
        let len = self.live_info.map_or(0, |i| i.length as usize);
        &self.banks[self.live][..len]
    }
    fn on_frame(&mut self, f: &Frame) {
        let (a, b) = self.banks.split_at_mut(1);
        let inactive = if self.live == 0 { &mut b[0] } else { &mut a[0] };
        if let Ok(Received::Event(Some(UploadEvent::Committed {
            len,
            crc,
            policy_id,
            version,
        }))) = self.rx.on_frame(f, inactive)
        {
            self.pending_swap = Some(PolicyInfo {
                policy_id,
                version,
                length: len,
                crc32: crc,
            });
        }
    }
    /// Tick boundary: swap if a commit is pending.
    fn tick(&mut self) {
        if let Some(info) = self.pending_swap.take() {
            self.live ^= 1;
            // As the node does: the live policy's CRC over the bank it now runs.
            let crc = crc32(&self.banks[self.live][..info.length as usize]);
            let found = PolicyInfo { crc32: crc, ..info };
            self.live_info = Some(found);
            self.rx.bank_swapped(found);
        }
    }
}

fn blob(n: usize, seed: u8) -> Vec<u8> {
    (0..n)
        .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
        .collect()
}

/// Run a sender against the node; stop after `max_frames` host frames.
fn drive(node: &mut Node, data: &[u8], id: u32, max_frames: usize) -> bool {
    let mut cfg = SenderConfig::classic(0);
    cfg.reply_timeout_ns = 1_000_000;
    let mut tx: UploadSender<'_> = UploadSender::new(data, id, 1, ARCH, cfg).unwrap();
    let mut sent = 0;
    let mut now = 0;
    while !tx.is_done() && sent < max_frames && now < 1_000_000_000 {
        now += 10_000;
        if let Some(f) = tx.poll_transmit(now) {
            node.on_frame(&f);
            sent += 1;
        }
        while let Some(f) = node.rx.poll_transmit() {
            tx.on_frame(now, &f).unwrap();
        }
        node.tick();
        while let Some(f) = node.rx.poll_transmit() {
            tx.on_frame(now, &f).unwrap();
        }
    }
    tx.is_done()
}

#[test]
fn cut_at_every_stage_keeps_the_live_bank() {
    let old = blob(20_000, 1);
    let new = blob(30_000, 2);
    // Cut after 1 frame (inside BEGIN), then at points through the chunks up to the last
    // few frames of the blob (30,000 bytes = 60 chunks of 73 frames).
    for cut in [1, 5, 500, 3000, 4300, 4350] {
        let mut node = Node::new(&old);
        assert!(!drive(&mut node, &new, 7, cut), "cut {cut} completed");
        assert_eq!(node.live_blob(), &old[..], "cut {cut}");
        assert_eq!(node.live, 0);
        assert_eq!(node.rx.active().unwrap().policy_id, 1);
        // Power loss: a fresh receiver knows only the live policy.
        node.rx = UploadReceiver::new(ReceiverConfig::new(0, FrameKind::Classic));
        node.rx.set_active(node.live_info);
        assert_eq!(node.live_blob(), &old[..]);
        // And the next full transfer goes through.
        assert!(drive(&mut node, &new, 8, usize::MAX));
        assert_eq!(node.live_blob(), &new[..]);
        assert_eq!(node.live, 1);
        assert_eq!(node.rx.active().unwrap().policy_id, 8);
    }
}

#[test]
fn abort_and_new_begin_drop_the_transfer() {
    let old = blob(10_000, 3);
    let mut node = Node::new(&old);
    assert!(!drive(&mut node, &blob(20_000, 4), 5, 800));
    assert_eq!(node.rx.state(), UploadState::Receiving);
    let (a, b) = node.banks.split_at_mut(1);
    let _ = a;
    assert_eq!(
        node.rx.on_msg(&HostMsg::Abort, &mut b[0]),
        Some(UploadEvent::Aborted)
    );
    assert_eq!(node.rx.state(), UploadState::Idle);
    assert_eq!(node.live_blob(), &old[..]);
    // A new BEGIN with other ids starts afresh and commits.
    let other = blob(15_000, 5);
    assert!(drive(&mut node, &other, 6, usize::MAX));
    assert_eq!(node.live_blob(), &other[..]);
    // Second commit round: the old live bank becomes the inactive one and is reused.
    let third = blob(12_345, 6);
    assert!(drive(&mut node, &third, 9, usize::MAX));
    assert_eq!(node.live, 0);
    assert_eq!(node.live_blob(), &third[..]);
}
