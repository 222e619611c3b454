//! The SDO client (CiA 301 7.2.4): expedited and segmented transfers to and from one
//! node's object dictionary, one at a time, each with a timeout and a bounded number
//! of attempts; aborts decoded and named, in either direction.
//!
//! Sans-IO: [`SdoClient::start`] returns the first frame to send; feed every frame
//! from the node ([`SdoClient::on_frame`]) and [`SdoClient::poll`] it at
//! [`SdoClient::deadline_ns`]; each returns the frame to send next, if any, and the
//! transfer's result once it ended.

use super::{cob, NodeId, Object};
use crate::Frame;

/// The abort codes of CiA 301 table 22.
pub const ABORT_CODES: &[(u32, &str)] = &[
    (0x0503_0000, "toggle bit not alternated"),
    (0x0504_0000, "SDO protocol timed out"),
    (0x0504_0001, "client/server command specifier not valid or unknown"),
    (0x0504_0002, "invalid block size"),
    (0x0504_0003, "invalid sequence number"),
    (0x0504_0004, "CRC error"),
    (0x0504_0005, "out of memory"),
    (0x0601_0000, "unsupported access to an object"),
    (0x0601_0001, "attempt to read a write only object"),
    (0x0601_0002, "attempt to write a read only object"),
    (0x0602_0000, "object does not exist in the object dictionary"),
    (0x0604_0041, "object cannot be mapped to the PDO"),
    (0x0604_0042, "the number and length of the objects to be mapped would exceed PDO length"),
    (0x0604_0043, "general parameter incompatibility"),
    (0x0604_0047, "general internal incompatibility in the device"),
    (0x0606_0000, "access failed due to a hardware error"),
    (0x0607_0010, "data type does not match, length of service parameter does not match"),
    (0x0607_0012, "data type does not match, length of service parameter too high"),
    (0x0607_0013, "data type does not match, length of service parameter too low"),
    (0x0609_0011, "sub-index does not exist"),
    (0x0609_0030, "invalid value for parameter (download only)"),
    (0x0609_0031, "value of parameter written too high (download only)"),
    (0x0609_0032, "value of parameter written too low (download only)"),
    (0x0609_0036, "maximum value is less than minimum value"),
    (0x060A_0023, "resource not available: SDO connection"),
    (0x0800_0000, "general error"),
    (0x0800_0020, "data cannot be transferred or stored to the application"),
    (0x0800_0021, "data cannot be transferred or stored to the application because of local control"),
    (0x0800_0022, "data cannot be transferred or stored to the application because of the present device state"),
    (0x0800_0023, "object dictionary dynamic generation fails or no object dictionary is present"),
    (0x0800_0024, "no data available"),
];

/// The name CiA 301 gives an abort code.
pub fn abort_name(code: u32) -> &'static str {
    ABORT_CODES.iter().find(|(c, _)| *c == code).map_or("an abort code CiA 301 does not define", |(_, n)| n)
}

/// What a transfer does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoRequest {
    /// Write `data` (any length; up to 4 bytes expedited) to the object.
    Download { object: Object, data: Vec<u8> },
    /// Read the object.
    Upload { object: Object },
}

impl SdoRequest {
    pub fn object(&self) -> Object {
        match self {
            SdoRequest::Download { object, .. } | SdoRequest::Upload { object } => *object,
        }
    }
}

/// How a transfer failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SdoError {
    #[error("{node} aborted the SDO transfer of {object}: 0x{code:08X} ({})", abort_name(*code))]
    Aborted { node: NodeId, object: Object, code: u32 },
    #[error("{node} did not answer the SDO transfer of {object} ({attempts} attempts of {timeout_ms} ms)")]
    Timeout { node: NodeId, object: Object, attempts: u32, timeout_ms: u64 },
    #[error("{node} answered the SDO transfer of {object} out of protocol: {why}")]
    Protocol { node: NodeId, object: Object, why: &'static str },
    #[error("an SDO transfer to {node} is already under way")]
    Busy { node: NodeId },
}

/// One step of a transfer: a frame to send, and the result once it ended (the read
/// bytes of an upload, nothing for a download).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SdoStep {
    pub send: Option<Frame>,
    pub done: Option<Result<Vec<u8>, SdoError>>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Phase {
    /// The initiate request is out.
    Initiate,
    /// A download segment is out: bytes before `offset` were sent; `toggle` its bit.
    Downloading { offset: usize, toggle: bool },
    /// An upload segment request is out; `buf` what came so far.
    Uploading { buf: Vec<u8>, toggle: bool, size: Option<usize> },
}

#[derive(Debug, Clone)]
struct Transfer {
    req: SdoRequest,
    phase: Phase,
    attempt: u32,
    sent_ns: u64,
    last: Frame,
}

/// The SDO client of one node.
#[derive(Debug, Clone)]
pub struct SdoClient {
    node: NodeId,
    timeout_ns: u64,
    attempts: u32,
    transfer: Option<Transfer>,
    strays: u64,
}

fn header(cmd: u8, o: Object) -> [u8; 8] {
    let [lo, hi] = o.index.to_le_bytes();
    [cmd, lo, hi, o.sub, 0, 0, 0, 0]
}

impl SdoClient {
    /// A client whose every request waits `timeout_ns` for its answer, and is tried
    /// `attempts` times (at least once) from its start before it fails.
    pub fn new(node: NodeId, timeout_ns: u64, attempts: u32) -> Self {
        Self { node, timeout_ns, attempts: attempts.max(1), transfer: None, strays: 0 }
    }

    /// Answers ignored because they named another object than the transfer's.
    pub fn strays(&self) -> u64 {
        self.strays
    }

    pub fn is_busy(&self) -> bool {
        self.transfer.is_some()
    }

    fn tx(&self, data: [u8; 8]) -> Frame {
        Frame::data(cob::SDO_RX + u16::from(self.node.get()), &data)
    }

    fn initiate(&self, req: &SdoRequest) -> Frame {
        match req {
            SdoRequest::Upload { object } => self.tx(header(0x40, *object)),
            SdoRequest::Download { object, data } if data.len() <= 4 && !data.is_empty() => {
                let n = (4 - data.len()) as u8;
                let mut d = header(0x23 | (n << 2), *object);
                d[4..4 + data.len()].copy_from_slice(data);
                self.tx(d)
            }
            SdoRequest::Download { object, data } => {
                let mut d = header(0x21, *object);
                d[4..].copy_from_slice(&(data.len() as u32).to_le_bytes());
                self.tx(d)
            }
        }
    }

    /// Starts `req` at `now_ns`: the frame to send.
    pub fn start(&mut self, req: SdoRequest, now_ns: u64) -> Result<Frame, SdoError> {
        if self.transfer.is_some() {
            return Err(SdoError::Busy { node: self.node });
        }
        let last = self.initiate(&req);
        self.transfer = Some(Transfer { req, phase: Phase::Initiate, attempt: 1, sent_ns: now_ns, last });
        Ok(last)
    }

    /// When [`SdoClient::poll`] next has something to do.
    pub fn deadline_ns(&self) -> Option<u64> {
        self.transfer.as_ref().map(|t| t.sent_ns + self.timeout_ns)
    }

    /// At `now_ns`: a request unanswered for the timeout is started again, or fails
    /// after the last attempt (an abort 0x05040000 is sent to the node then).
    pub fn poll(&mut self, now_ns: u64) -> SdoStep {
        let Some(t) = &mut self.transfer else { return SdoStep::default() };
        if now_ns < t.sent_ns + self.timeout_ns {
            return SdoStep::default();
        }
        let object = t.req.object();
        if t.attempt >= self.attempts {
            let attempts = t.attempt;
            self.transfer = None;
            let mut abort = header(0x80, object);
            abort[4..].copy_from_slice(&0x0504_0000u32.to_le_bytes());
            let timeout_ms = self.timeout_ns / 1_000_000;
            return SdoStep {
                send: Some(self.tx(abort)),
                done: Some(Err(SdoError::Timeout { node: self.node, object, attempts, timeout_ms })),
            };
        }
        let req = t.req.clone();
        let first = self.initiate(&req);
        let t = self.transfer.as_mut().expect("a transfer");
        t.attempt += 1;
        t.phase = Phase::Initiate;
        t.sent_ns = now_ns;
        t.last = first;
        SdoStep { send: Some(first), done: None }
    }

    fn fail(&mut self, why: &'static str) -> SdoStep {
        let t = self.transfer.take().expect("a transfer");
        let object = t.req.object();
        let mut abort = header(0x80, object);
        abort[4..].copy_from_slice(&0x0504_0001u32.to_le_bytes());
        SdoStep { send: Some(self.tx(abort)), done: Some(Err(SdoError::Protocol { node: self.node, object, why })) }
    }

    fn finish(&mut self, result: Vec<u8>) -> SdoStep {
        self.transfer = None;
        SdoStep { send: None, done: Some(Ok(result)) }
    }

    fn send(&mut self, data: [u8; 8], phase: Phase, now_ns: u64) -> SdoStep {
        let f = self.tx(data);
        let t = self.transfer.as_mut().expect("a transfer");
        t.phase = phase;
        t.sent_ns = now_ns;
        t.last = f;
        SdoStep { send: Some(f), done: None }
    }

    /// A frame from the bus: the server's answer moves the transfer on. Frames of
    /// other nodes and services are ignored.
    pub fn on_frame(&mut self, f: &Frame, now_ns: u64) -> SdoStep {
        if f.id != cob::SDO_TX + u16::from(self.node.get()) || f.rtr {
            return SdoStep::default();
        }
        let Some(t) = &self.transfer else { return SdoStep::default() };
        let d = f.payload();
        if d.len() != 8 {
            return self.fail("an SDO answer is 8 bytes");
        }
        let object = t.req.object();
        let cmd = d[0];
        let echoed = Object::new(u16::from_le_bytes([d[1], d[2]]), d[3]);
        // An answer naming another object is a stray (a late answer to an earlier
        // transfer, or to a request of another master): ignored, the request waits on.
        let names_object =
            cmd & 0xE0 == 0x80 || (cmd & 0xE0 == 0x60 || cmd & 0xE0 == 0x40) && t.phase == Phase::Initiate;
        if names_object && echoed != object {
            self.strays += 1;
            return SdoStep::default();
        }
        if cmd == 0x80 {
            let code = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
            self.transfer = None;
            return SdoStep { send: None, done: Some(Err(SdoError::Aborted { node: self.node, object, code })) };
        }
        match (&t.req, t.phase.clone()) {
            (SdoRequest::Download { data, .. }, Phase::Initiate) => {
                if cmd & 0xE0 != 0x60 || echoed != object {
                    return self.fail("no initiate download response for the object");
                }
                if data.len() <= 4 && !data.is_empty() {
                    return self.finish(Vec::new());
                }
                self.next_segment(0, false, now_ns)
            }
            (SdoRequest::Download { data, .. }, Phase::Downloading { offset, toggle }) => {
                if cmd & 0xE0 != 0x20 || (cmd & 0x10 != 0) != toggle {
                    return self.fail("no download segment response with the toggle bit sent");
                }
                let sent = (data.len() - offset).min(7);
                if offset + sent >= data.len() {
                    return self.finish(Vec::new());
                }
                self.next_segment(offset + sent, !toggle, now_ns)
            }
            (SdoRequest::Upload { .. }, Phase::Initiate) => {
                if cmd & 0xE0 != 0x40 || echoed != object {
                    return self.fail("no initiate upload response for the object");
                }
                let (expedited, sized) = (cmd & 0x02 != 0, cmd & 0x01 != 0);
                if expedited {
                    let len = if sized { 4 - usize::from((cmd >> 2) & 0x03) } else { 4 };
                    return self.finish(d[4..4 + len].to_vec());
                }
                let size = sized.then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
                let phase = Phase::Uploading { buf: Vec::new(), toggle: false, size };
                self.send([0x60, 0, 0, 0, 0, 0, 0, 0], phase, now_ns)
            }
            (SdoRequest::Upload { .. }, Phase::Uploading { mut buf, toggle, size }) => {
                if cmd & 0xE0 != 0x00 || (cmd & 0x10 != 0) != toggle {
                    return self.fail("no upload segment with the toggle bit requested");
                }
                let n = 7 - usize::from((cmd >> 1) & 0x07);
                buf.extend_from_slice(&d[1..1 + n]);
                if buf.len() > size.unwrap_or(usize::MAX).min(1 << 20) {
                    return self.fail("more upload data than the size announced");
                }
                if cmd & 0x01 != 0 {
                    if size.is_some_and(|s| s != buf.len()) {
                        return self.fail("upload data shorter than the size announced");
                    }
                    return self.finish(buf);
                }
                let next = !toggle;
                let req = [0x60 | (u8::from(next) << 4), 0, 0, 0, 0, 0, 0, 0];
                self.send(req, Phase::Uploading { buf, toggle: next, size }, now_ns)
            }
            (SdoRequest::Upload { .. }, Phase::Downloading { .. })
            | (SdoRequest::Download { .. }, Phase::Uploading { .. }) => {
                unreachable!("a transfer's phase is of its direction")
            }
        }
    }

    fn next_segment(&mut self, offset: usize, toggle: bool, now_ns: u64) -> SdoStep {
        let t = self.transfer.as_ref().expect("a transfer");
        let SdoRequest::Download { data, .. } = &t.req else { unreachable!("a download") };
        let n = (data.len() - offset).min(7);
        let last = offset + n >= data.len();
        let mut d = [0u8; 8];
        d[0] = (u8::from(toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
        d[1..1 + n].copy_from_slice(&data[offset..offset + n]);
        self.send(d, Phase::Downloading { offset, toggle }, now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: u8 = 5;

    fn client() -> SdoClient {
        SdoClient::new(NodeId::new(N).unwrap(), 100_000_000, 3)
    }

    fn from_server(bytes: [u8; 8]) -> Frame {
        Frame::data(0x580 + u16::from(N), &bytes)
    }

    const MODE: Object = Object::new(0x6060, 0);

    #[test]
    fn expedited_transfers_use_cia_301s_command_bytes() {
        let mut c = client();
        // 1, 2 and 4 bytes down: 0x2F, 0x2B, 0x23 (CiA 301 7.2.4.3.3).
        for (data, cmd) in [(vec![3u8], 0x2F), (vec![1, 2], 0x2B), (vec![1, 2, 3, 4], 0x23)] {
            let f = c.start(SdoRequest::Download { object: MODE, data: data.clone() }, 0).unwrap();
            assert_eq!(f.id, 0x605);
            assert_eq!(f.payload()[..4], [cmd, 0x60, 0x60, 0x00]);
            assert_eq!(&f.payload()[4..4 + data.len()], &data[..]);
            let step = c.on_frame(&from_server([0x60, 0x60, 0x60, 0, 0, 0, 0, 0]), 1);
            assert_eq!(step, SdoStep { send: None, done: Some(Ok(vec![])) });
        }
        // One byte up: 0x40, then 0x4F with the byte.
        let f = c.start(SdoRequest::Upload { object: Object::new(0x6061, 0) }, 0).unwrap();
        assert_eq!(f.payload(), [0x40, 0x61, 0x60, 0, 0, 0, 0, 0]);
        let step = c.on_frame(&from_server([0x4F, 0x61, 0x60, 0, 3, 0, 0, 0]), 1);
        assert_eq!(step.done, Some(Ok(vec![3])));
        let f = c.start(SdoRequest::Upload { object: Object::new(0x1000, 0) }, 0).unwrap();
        assert_eq!(f.payload()[0], 0x40);
        let step = c.on_frame(&from_server([0x43, 0x00, 0x10, 0, 0x92, 0x01, 0x02, 0x00]), 1);
        assert_eq!(step.done, Some(Ok(vec![0x92, 0x01, 0x02, 0x00])), "device type 402, as little-endian bytes");
    }

    #[test]
    fn segmented_transfers_alternate_the_toggle_bit_and_end_on_the_last_segment() {
        let name = b"ABCDEFGHIJ".to_vec();
        let o = Object::new(0x1008, 0);
        let mut c = client();
        c.start(SdoRequest::Upload { object: o }, 0).unwrap();
        let s = c.on_frame(&from_server([0x41, 0x08, 0x10, 0, 10, 0, 0, 0]), 1);
        assert_eq!(s.send.unwrap().payload(), [0x60, 0, 0, 0, 0, 0, 0, 0]);
        let s = c.on_frame(&from_server([0x00, b'A', b'B', b'C', b'D', b'E', b'F', b'G']), 2);
        assert_eq!(s.send.unwrap().payload()[0], 0x70);
        let s = c.on_frame(&from_server([0x19, b'H', b'I', b'J', 0, 0, 0, 0]), 3);
        assert_eq!(s, SdoStep { send: None, done: Some(Ok(name.clone())) });

        let f = c.start(SdoRequest::Download { object: o, data: name.clone() }, 0).unwrap();
        assert_eq!(f.payload(), [0x21, 0x08, 0x10, 0, 10, 0, 0, 0]);
        let s = c.on_frame(&from_server([0x60, 0x08, 0x10, 0, 0, 0, 0, 0]), 1);
        assert_eq!(s.send.unwrap().payload(), [0x00, b'A', b'B', b'C', b'D', b'E', b'F', b'G']);
        let s = c.on_frame(&from_server([0x20, 0, 0, 0, 0, 0, 0, 0]), 2);
        assert_eq!(s.send.unwrap().payload(), [0x19, b'H', b'I', b'J', 0, 0, 0, 0]);
        // A response with the wrong toggle bit is out of protocol: the client aborts.
        let s = c.on_frame(&from_server([0x20, 0, 0, 0, 0, 0, 0, 0]), 3);
        assert!(matches!(s.done, Some(Err(SdoError::Protocol { .. }))), "{s:?}");
        assert_eq!(s.send.unwrap().payload()[..1], [0x80]);
    }

    #[test]
    fn aborts_are_named_and_unanswered_requests_are_retried_then_fail() {
        let mut c = client();
        c.start(SdoRequest::Upload { object: Object::new(0x2000, 1) }, 0).unwrap();
        let s = c.on_frame(&from_server([0x80, 0x00, 0x20, 1, 0x00, 0x00, 0x02, 0x06]), 1);
        let e = s.done.unwrap().unwrap_err();
        assert_eq!(
            e,
            SdoError::Aborted { node: NodeId::new(N).unwrap(), object: Object::new(0x2000, 1), code: 0x0602_0000 }
        );
        assert!(e.to_string().contains("0x2000:01") && e.to_string().contains("object does not exist"), "{e}");
        assert_eq!(abort_name(0x0601_0002), "attempt to write a read only object");
        assert_eq!(abort_name(0x0609_0030), "invalid value for parameter (download only)");

        let f = c.start(SdoRequest::Upload { object: MODE }, 0).unwrap();
        assert_eq!(
            c.start(SdoRequest::Upload { object: MODE }, 0),
            Err(SdoError::Busy { node: NodeId::new(N).unwrap() })
        );
        assert_eq!(c.poll(99_999_999), SdoStep::default());
        assert_eq!(c.poll(100_000_000).send, Some(f), "attempt 2");
        assert_eq!(c.poll(200_000_000).send, Some(f), "attempt 3");
        let s = c.poll(300_000_000);
        assert_eq!(s.send.unwrap().payload(), [0x80, 0x60, 0x60, 0, 0x00, 0x00, 0x04, 0x05], "abort: SDO timed out");
        assert!(matches!(s.done, Some(Err(SdoError::Timeout { attempts: 3, .. }))));
        assert!(!c.is_busy());
        // Another node's answers are not this client's.
        c.start(SdoRequest::Upload { object: MODE }, 0).unwrap();
        assert_eq!(c.on_frame(&Frame::data(0x586, &[0x4F, 0x60, 0x60, 0, 3, 0, 0, 0]), 1), SdoStep::default());
        // An answer for another object (a late one, to an earlier transfer) is a
        // stray: counted and ignored, the transfer waits on for its own.
        assert_eq!(c.on_frame(&from_server([0x4F, 0x61, 0x60, 0, 3, 0, 0, 0]), 1), SdoStep::default());
        assert_eq!(c.on_frame(&from_server([0x80, 0x61, 0x60, 0, 0, 0, 2, 6]), 1), SdoStep::default());
        assert_eq!((c.strays(), c.is_busy()), (2, true));
        assert_eq!(c.on_frame(&from_server([0x4F, 0x60, 0x60, 0, 3, 0, 0, 0]), 1).done, Some(Ok(vec![3])));
        // An answer of the wrong kind for the object is out of protocol.
        c.start(SdoRequest::Upload { object: MODE }, 0).unwrap();
        assert!(matches!(
            c.on_frame(&from_server([0x60, 0x60, 0x60, 0, 0, 0, 0, 0]), 1).done,
            Some(Err(SdoError::Protocol { .. }))
        ));
    }

    #[test]
    fn any_answer_ends_or_keeps_the_transfer_and_a_timeout_always_ends_it() {
        for cmd in 0..=255u8 {
            for len in [0usize, 3, 8] {
                for req in
                    [SdoRequest::Upload { object: MODE }, SdoRequest::Download { object: MODE, data: vec![7; 9] }]
                {
                    let mut c = client();
                    c.start(req, 0).unwrap();
                    let b = [cmd, 0x60, 0x60, 0, 0xFF, 0xFF, 0xFF, 0xFF];
                    let _ = c.on_frame(&Frame::data(0x585, &b[..len]), 1);
                    let _ = c.on_frame(&Frame::data(0x585, &[cmd; 8]), 2);
                    let mut t = 0;
                    while c.is_busy() && t < 10 {
                        t += 1;
                        let _ = c.poll(t * 100_000_000);
                    }
                    assert!(!c.is_busy(), "command 0x{cmd:02X}, {len} bytes: still busy after the attempts");
                }
            }
        }
    }
}
