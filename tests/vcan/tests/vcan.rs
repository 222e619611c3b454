//! The vcan test suite: proves a SocketCAN interface works end to end with the
//! `socketcan` crate and its tokio support. Needs vcan0 and vcan1 up; run it with
//! `tests/vcan/run`, where it fails (does not skip) if they are missing.

use socketcan::tokio::CanSocket as AsyncCanSocket;
use socketcan::{
    CanDataFrame, CanErrorFrame, CanFilter, CanFrame, CanRemoteFrame, EmbeddedFrame, ExtendedId, Id, SocketOptions,
    StandardId,
};
use std::os::fd::AsRawFd;
use std::time::Duration;
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(10);

/// An async socket on `iface` receiving only ids matching (id, mask).
fn open(iface: &str, id: u32, mask: u32) -> AsyncCanSocket {
    let s = AsyncCanSocket::open(iface)
        .unwrap_or_else(|e| panic!("cannot open {iface} (is vcan up? run through tests/vcan/run): {e}"));
    s.set_filters(&[CanFilter::new(id, mask)]).unwrap();
    vcan_tests::set_recv_buffer(s.as_raw_fd(), 4 << 20).unwrap();
    s
}

fn std_id(id: u16) -> StandardId {
    StandardId::new(id).unwrap()
}

async fn recv(s: &AsyncCanSocket) -> CanFrame {
    timeout(WAIT, s.read_frame()).await.expect("a frame arrives in time").expect("read succeeds")
}

#[test]
fn vcan0_and_vcan1_are_can_interfaces_and_up() {
    for iface in ["vcan0", "vcan1"] {
        let ty = std::fs::read_to_string(format!("/sys/class/net/{iface}/type"))
            .unwrap_or_else(|e| panic!("{iface} missing: {e}"));
        assert_eq!(ty.trim(), "280", "{iface} is not ARPHRD_CAN");
        let flags = std::fs::read_to_string(format!("/sys/class/net/{iface}/flags")).unwrap();
        let flags = u32::from_str_radix(flags.trim().trim_start_matches("0x"), 16).unwrap();
        assert_ne!(flags & libc::IFF_UP as u32, 0, "{iface} is down");
    }
}

#[tokio::test]
async fn frames_sent_by_one_socket_arrive_at_another() {
    let rx = open("vcan0", 0x100, 0x7F0);
    let tx = open("vcan0", 0x100, 0x7F0);
    let frames = [
        CanFrame::Data(CanDataFrame::new(std_id(0x101), &[1, 2, 3]).unwrap()),
        CanFrame::Data(CanDataFrame::new(std_id(0x10F), &[]).unwrap()),
        CanFrame::Data(CanDataFrame::new(std_id(0x102), &[0xFF; 8]).unwrap()),
    ];
    for f in &frames {
        tx.write_frame(*f).await.unwrap();
    }
    for f in &frames {
        assert_eq!(recv(&rx).await, *f);
    }
    // Extended (29-bit) ids too.
    let rx_ext = open("vcan0", 0x1ABC_DE00 | libc::CAN_EFF_FLAG, 0x1FFF_FF00 | libc::CAN_EFF_FLAG);
    let ext = CanFrame::Data(CanDataFrame::new(ExtendedId::new(0x1ABC_DE42).unwrap(), &[9, 8, 7, 6]).unwrap());
    tx.write_frame(ext).await.unwrap();
    let got = recv(&rx_ext).await;
    assert_eq!(got, ext);
    assert_eq!(got.id(), Id::Extended(ExtendedId::new(0x1ABC_DE42).unwrap()));
}

#[tokio::test]
async fn remote_frames_keep_their_length_and_carry_no_data() {
    let rx = open("vcan0", 0x200, 0x7F0);
    let tx = open("vcan0", 0x200, 0x7F0);
    let rtr = CanFrame::Remote(CanRemoteFrame::new_remote(std_id(0x209), 8).unwrap());
    tx.write_frame(rtr).await.unwrap();
    let got = recv(&rx).await;
    assert!(matches!(got, CanFrame::Remote(_)), "{got:?}");
    assert!(got.is_remote_frame());
    assert_eq!((got.dlc(), got.data().len()), (8, 0));
    assert_eq!(got.id(), Id::Standard(std_id(0x209)));
}

#[tokio::test]
async fn error_frames_reach_only_sockets_that_ask_for_them() {
    let with = open("vcan0", 0x300, 0x7F0);
    with.set_error_filter_accept_all().unwrap();
    let without = open("vcan0", 0x300, 0x7F0);
    let tx = open("vcan0", 0x300, 0x7F0);
    // Controller problem (0x004) with "RX buffer overflow" in data[1].
    let err = CanErrorFrame::new_error(0x004, &[0, 0x01]).unwrap();
    tx.write_frame(CanFrame::Error(err)).await.unwrap();
    // And a marker data frame after it, to know the error frame has passed.
    let marker = CanFrame::Data(CanDataFrame::new(std_id(0x301), &[0xAA]).unwrap());
    tx.write_frame(marker).await.unwrap();
    let got = recv(&with).await;
    let CanFrame::Error(e) = got else { panic!("expected an error frame, got {got:?}") };
    assert_eq!(e.error_bits(), 0x004);
    assert_eq!(e.data()[1], 0x01);
    assert_eq!(recv(&with).await, marker);
    assert_eq!(recv(&without).await, marker, "a socket without an error filter sees no error frame");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_of_5000_frames_arrives_complete_and_in_order() {
    // SocketCAN has no flow control: a receive queue that overflows drops frames. The
    // sender keeps at most WINDOW frames ahead of the receiver (well within a default
    // socket buffer), as a protocol with acknowledgements would; within that, nothing
    // may be lost or reordered.
    const N: u64 = 5000;
    const WINDOW: u64 = 128;
    let received = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let rx = open("vcan0", 0x400, 0x7FF);
    let tx = open("vcan0", 0x400, 0x7FF);
    let seen = received.clone();
    let reader = tokio::spawn(async move {
        let mut next = 0u64;
        while next < N {
            let f = recv(&rx).await;
            let seq = u64::from_le_bytes(f.data().try_into().expect("8-byte payload"));
            assert_eq!(seq, next, "frame lost or reordered");
            next += 1;
            seen.store(next, std::sync::atomic::Ordering::Release);
        }
        next
    });
    let start = std::time::Instant::now();
    for seq in 0..N {
        while seq >= received.load(std::sync::atomic::Ordering::Acquire) + WINDOW {
            assert!(
                start.elapsed() < WAIT * 6,
                "receiver stalled at {}",
                received.load(std::sync::atomic::Ordering::Acquire)
            );
            tokio::time::sleep(Duration::from_micros(100)).await;
        }
        let f = CanFrame::Data(CanDataFrame::new(std_id(0x400), &seq.to_le_bytes()).unwrap());
        loop {
            match tx.write_frame(f).await {
                Ok(()) => break,
                Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => {
                    tokio::time::sleep(Duration::from_micros(200)).await
                }
                Err(e) => panic!("write {seq}: {e}"),
            }
        }
    }
    assert_eq!(reader.await.unwrap(), N);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_can_user_killed_mid_stream_leaves_whole_frames_and_a_working_bus() {
    let rx = open("vcan0", 0x500, 0x7FF);
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_can-burst"))
        .args(["vcan0", &0x500.to_string()])
        .spawn()
        .unwrap();
    // Let it stream, then kill it mid-stream.
    let mut seqs = Vec::new();
    while seqs.len() < 300 {
        let f = recv(&rx).await;
        seqs.push(u64::from_le_bytes(f.data().try_into().expect("whole 8-byte frames only")));
    }
    // SAFETY: kill(2) on our own child with SIGKILL.
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    let status = child.wait().unwrap();
    assert!(!status.success(), "can-burst was killed");
    // Whatever was queued still arrives whole; then the stream stops.
    while let Ok(Ok(f)) = timeout(Duration::from_millis(500), rx.read_frame()).await {
        seqs.push(u64::from_le_bytes(f.data().try_into().expect("whole 8-byte frames only")));
    }
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "frames lost or reordered around the kill");
    assert_eq!(seqs[0], 0);
    // The bus still works for everyone else.
    let tx = open("vcan0", 0x501, 0x7FF);
    let rx2 = open("vcan0", 0x501, 0x7FF);
    let f = CanFrame::Data(CanDataFrame::new(std_id(0x501), &[4, 2]).unwrap());
    tx.write_frame(f).await.unwrap();
    assert_eq!(recv(&rx2).await, f);
}

#[tokio::test]
async fn vcan0_and_vcan1_are_separate_buses() {
    let on1 = open("vcan1", 0x600, 0x7F0);
    let on0 = open("vcan0", 0x600, 0x7F0);
    let tx0 = open("vcan0", 0x600, 0x7F0);
    let tx1 = open("vcan1", 0x600, 0x7F0);
    let f0 = CanFrame::Data(CanDataFrame::new(std_id(0x600), &[0]).unwrap());
    let f1 = CanFrame::Data(CanDataFrame::new(std_id(0x601), &[1]).unwrap());
    tx0.write_frame(f0).await.unwrap();
    tx1.write_frame(f1).await.unwrap();
    assert_eq!(recv(&on0).await, f0);
    assert_eq!(recv(&on1).await, f1, "vcan1 sees only its own frame");
}

/// Runs tests/vcan/canopen_master.py with `args` (after the interface and the
/// virtual-drive binary): its checks must all pass, `checks` of them.
fn python_canopen_master(mode: &[&str], nodes: &[&str], checks: usize) {
    let python = vcan_tests::repo().join("target/tmp/vcan-py/bin/python");
    assert!(python.exists(), "{} is missing: run tests/vcan/setup", python.display());
    let out = std::process::Command::new(python)
        .arg(vcan_tests::repo().join("tests/vcan/canopen_master.py"))
        .args(mode)
        .arg("vcan1")
        .arg(vcan_tests::bin("virtual-drive"))
        .args(nodes)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(said.contains("canopen master: all checks passed"), "{said}");
    assert_eq!(said.lines().filter(|l| l.starts_with("ok: ")).count(), checks, "{said}");
}

/// A plain python-canopen master (no EDS, an empty object dictionary of its own)
/// against `virtual-drive --drive cia402 --nodes 1,2`: boot-up, heartbeat, 0x1000, the
/// CiA 402 state machine by SDO, 0x60FF -> 0x606C, a position that increases, and SDO
/// abort 0x06020000 for a missing object (tests/vcan/canopen_master.py); and
/// python-can's periodic sends through CAN_BCM.
#[test]
fn a_python_canopen_master_brings_up_and_drives_the_emulated_cia402_drives() {
    // Boot-up, then per node 9 checks, then CAN_BCM.
    python_canopen_master(&[], &["1", "2"], 1 + 2 * 9 + 1);
}

/// The same master against `virtual-drive --drive zlac8015d --nodes 1`: both motors on
/// sub-indices 1 and 2, and both targets at once through 0x60FF:03.
#[test]
fn a_python_canopen_master_drives_both_motors_of_the_emulated_zlac8015d() {
    // Boot-up; heartbeat, 0x1000, mode, 3 controlwords; 2 per motor; 0x60FF:03; abort; CAN_BCM.
    python_canopen_master(&["--zlac8015d"], &["1"], 1 + 6 + 2 * 2 + 1 + 1 + 1);
}

/// Runs tests/vcan/canopen_402.py: python-canopen's `BaseNode402` with the shipped EDS
/// `eds` against `virtual-drive --drive ...`; its checks must all pass, `checks` of them.
fn python_canopen_402(mode: &[&str], eds: &str, nodes: &[&str], checks: usize) {
    let python = vcan_tests::repo().join("target/tmp/vcan-py/bin/python");
    assert!(python.exists(), "{} is missing: run tests/vcan/setup", python.display());
    let out = std::process::Command::new(python)
        .arg(vcan_tests::repo().join("tests/vcan/canopen_402.py"))
        .args(mode)
        .arg("vcan1")
        .arg(vcan_tests::bin("virtual-drive"))
        .arg(vcan_tests::repo().join(eds))
        .args(nodes)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(said.contains("python-canopen BaseNode402 drove"), "{said}");
    assert_eq!(said.lines().filter(|l| l.starts_with("ok: ")).count(), checks, "{said}");
}

/// python-canopen's CiA 402 master (`BaseNode402`) with deploy/can/eds/virtual-cia402.eds
/// brings each emulated drive to OPERATION ENABLED in profile velocity, sets a target
/// velocity by PDO and by SDO and reads it back, sees it reached within the lag, and
/// faults and resets the node (tests/vcan/canopen_402.py).
#[test]
fn python_canopens_cia402_master_with_the_shipped_eds_drives_faults_and_resets_the_emulated_drives() {
    // Per node: boot-up, mapping, event timers, mode, enabled, 2 + 2 targets, EMCY,
    // FAULT, reset.
    python_canopen_402(&[], "deploy/can/eds/virtual-cia402.eds", &["1", "2"], 2 * 12);
}

/// The same with deploy/can/eds/virtual-zlac8015d.eds, both motors of the one node.
#[test]
fn python_canopens_cia402_master_with_the_shipped_eds_drives_both_motors_of_the_emulated_zlac8015d() {
    python_canopen_402(&["--zlac8015d"], "deploy/can/eds/virtual-zlac8015d.eds", &["1"], 12);
}
