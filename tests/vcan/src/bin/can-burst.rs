//! `can-burst IFACE ID`: sends data frames with id ID and an 8-byte little-endian
//! sequence number, about 2000 a second (slow enough for a reader in a TCG guest),
//! until killed. A CAN user for the suite's kill-mid-stream test.

use socketcan::{CanDataFrame, CanFrame, CanSocket, EmbeddedFrame, Socket, StandardId};

fn main() {
    let mut args = std::env::args().skip(1);
    let (Some(iface), Some(id)) = (args.next(), args.next()) else {
        eprintln!("usage: can-burst IFACE ID");
        std::process::exit(2);
    };
    let id: u16 = id.parse().expect("ID is a number");
    let socket = CanSocket::open(&iface).unwrap_or_else(|e| {
        eprintln!("can-burst: cannot open {iface}: {e}");
        std::process::exit(1);
    });
    let id = StandardId::new(id).expect("an 11-bit id");
    for seq in 0u64.. {
        let frame = CanFrame::Data(CanDataFrame::new(id, &seq.to_le_bytes()).expect("8 bytes fit"));
        loop {
            match socket.write_frame(&frame) {
                Ok(()) => break,
                // The queue is full (ENOBUFS): let the readers catch up.
                Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => {
                    std::thread::sleep(std::time::Duration::from_micros(200))
                }
                Err(e) => {
                    eprintln!("can-burst: write failed: {e}");
                    std::process::exit(1);
                }
            }
        }
        std::thread::sleep(std::time::Duration::from_micros(500));
    }
}
