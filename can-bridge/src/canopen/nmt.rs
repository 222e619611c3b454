//! NMT (CiA 301 7.2.8): the master's node-control commands, the heartbeat consumer (a
//! producer's boot-up and state on 0x700 + id, and its silence) and the heartbeat
//! producer (the bridge's own, which the drives' consumers watch: 0x1016).

use super::{cob, NodeId};
use crate::Frame;

/// An NMT node-control command (CiA 301 table 43).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    Start,
    Stop,
    EnterPreOperational,
    ResetNode,
    ResetCommunication,
}

impl NmtCommand {
    pub const fn specifier(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::EnterPreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
        }
    }

    pub fn from_specifier(cs: u8) -> Option<Self> {
        [Self::Start, Self::Stop, Self::EnterPreOperational, Self::ResetNode, Self::ResetCommunication]
            .into_iter()
            .find(|c| c.specifier() == cs)
    }

    /// The command to `node` (`None`: every node).
    pub fn frame(self, node: Option<NodeId>) -> Frame {
        Frame::data(cob::NMT, &[self.specifier(), node.map_or(0, NodeId::get)])
    }

    /// An NMT frame: the command and its node (0: all), if it is one.
    pub fn decode(f: &Frame) -> Option<(Self, u8)> {
        match (f.id, f.rtr, f.payload()) {
            (cob::NMT, false, [cs, node]) => Some((Self::from_specifier(*cs)?, *node)),
            _ => None,
        }
    }
}

/// A node's NMT state as its heartbeat says (CiA 301 table 53).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    BootUp,
    Stopped,
    Operational,
    PreOperational,
}

impl NmtState {
    pub const fn code(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    pub fn from_code(c: u8) -> Option<Self> {
        [Self::BootUp, Self::Stopped, Self::Operational, Self::PreOperational].into_iter().find(|s| s.code() == c)
    }

    /// The heartbeat (or boot-up) frame of `node` in this state.
    pub fn heartbeat(self, node: NodeId) -> Frame {
        Frame::data(cob::HEARTBEAT + u16::from(node.get()), &[self.code()])
    }
}

/// Why a heartbeat frame was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HeartbeatError {
    #[error("a heartbeat is one byte, this one has {0}")]
    Length(usize),
    #[error("heartbeat state 0x{0:02X} is none of CiA 301's")]
    State(u8),
}

/// A heartbeat (or boot-up) frame: its node and state; `None` for frames that are no
/// heartbeat, an error for a malformed one.
pub fn decode_heartbeat(f: &Frame) -> Option<Result<(NodeId, NmtState), HeartbeatError>> {
    let node = f.id.checked_sub(cob::HEARTBEAT).filter(|n| (1..=127).contains(n))?;
    let node = NodeId::new(node as u8)?;
    if f.rtr {
        return None; // node guarding's request, not a heartbeat
    }
    Some(match f.payload() {
        [c] => NmtState::from_code(*c).map(|s| (node, s)).ok_or(HeartbeatError::State(*c)),
        other => Err(HeartbeatError::Length(other.len())),
    })
}

/// What the consumer concluded from a heartbeat or the lack of one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// The node sent its boot-up message: it (re)started and lost its configuration.
    BootUp,
    /// The node changed state.
    State(NmtState),
    /// No heartbeat for longer than the consumer time: the node or its link is lost.
    Lost { silent_ns: u64 },
}

/// The heartbeat consumer of one node (CiA 301 7.2.8.3.2.2): its state, when it was
/// last heard, and the consumer time after which silence is a loss.
#[derive(Debug, Clone)]
pub struct HeartbeatConsumer {
    node: NodeId,
    timeout_ns: u64,
    state: Option<NmtState>,
    last_ns: Option<u64>,
    lost: bool,
}

impl HeartbeatConsumer {
    /// Watches `node`; silence longer than `timeout_ns` after its first heartbeat is a loss.
    pub fn new(node: NodeId, timeout_ns: u64) -> Self {
        Self { node, timeout_ns, state: None, last_ns: None, lost: false }
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The state it last reported.
    pub fn state(&self) -> Option<NmtState> {
        self.state
    }

    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Nanoseconds since it was last heard, at `now_ns`.
    pub fn age_ns(&self, now_ns: u64) -> Option<u64> {
        self.last_ns.map(|t| now_ns.saturating_sub(t))
    }

    /// A heartbeat of this node at `now_ns`.
    pub fn on_heartbeat(&mut self, state: NmtState, now_ns: u64) -> Option<HeartbeatEvent> {
        self.last_ns = Some(now_ns);
        self.lost = false;
        let before = self.state.replace(state);
        match state {
            NmtState::BootUp => Some(HeartbeatEvent::BootUp),
            s if before != Some(s) => Some(HeartbeatEvent::State(s)),
            _ => None,
        }
    }

    /// At `now_ns`: a loss, once, when the node was heard and then fell silent.
    pub fn poll(&mut self, now_ns: u64) -> Option<HeartbeatEvent> {
        let silent_ns = self.age_ns(now_ns)?;
        if self.lost || silent_ns <= self.timeout_ns {
            return None;
        }
        self.lost = true;
        Some(HeartbeatEvent::Lost { silent_ns })
    }

    /// When [`HeartbeatConsumer::poll`] next has something to say.
    pub fn deadline_ns(&self) -> Option<u64> {
        self.last_ns.filter(|_| !self.lost).map(|t| t + self.timeout_ns + 1)
    }
}

/// A heartbeat producer (CiA 301 7.2.8.3.2.2): the node's state on 0x700 + id every
/// period, the first at once.
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    node: NodeId,
    period_ns: u64,
    next_ns: Option<u64>,
}

impl HeartbeatProducer {
    pub fn new(node: NodeId, period_ns: u64) -> Self {
        Self { node, period_ns: period_ns.max(1), next_ns: None }
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    /// At `now_ns`: the heartbeat in `state`, if one is due. A late call sends one and
    /// counts the next period from now (no burst to catch up).
    pub fn poll(&mut self, state: NmtState, now_ns: u64) -> Option<Frame> {
        if self.next_ns.is_some_and(|t| now_ns < t) {
            return None;
        }
        let next = self.next_ns.map_or(now_ns, |t| t + self.period_ns);
        self.next_ns = Some(if next > now_ns { next } else { now_ns + self.period_ns });
        Some(state.heartbeat(self.node))
    }

    /// When the next heartbeat is due (now, before the first).
    pub fn deadline_ns(&self) -> u64 {
        self.next_ns.unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    #[test]
    fn nmt_commands_are_cia_301s_bytes_and_decode_back() {
        // CiA 301 table 43: cs, then the node (0 = all).
        assert_eq!(NmtCommand::Start.frame(Some(node(3))), Frame::data(0, &[0x01, 3]));
        assert_eq!(NmtCommand::EnterPreOperational.frame(None), Frame::data(0, &[0x80, 0]));
        assert_eq!(NmtCommand::ResetCommunication.frame(Some(node(127))).payload(), [0x82, 127]);
        for c in [
            NmtCommand::Start,
            NmtCommand::Stop,
            NmtCommand::EnterPreOperational,
            NmtCommand::ResetNode,
            NmtCommand::ResetCommunication,
        ] {
            assert_eq!(NmtCommand::decode(&c.frame(Some(node(9)))), Some((c, 9)));
        }
        assert_eq!(NmtCommand::decode(&Frame::data(0, &[0x03, 1])), None);
        assert_eq!(NmtCommand::decode(&Frame::data(0, &[0x01])), None);
    }

    #[test]
    fn heartbeats_decode_and_malformed_ones_are_named() {
        assert_eq!(decode_heartbeat(&Frame::data(0x705, &[0x05])), Some(Ok((node(5), NmtState::Operational))));
        assert_eq!(decode_heartbeat(&Frame::data(0x77F, &[0x00])), Some(Ok((node(127), NmtState::BootUp))));
        assert_eq!(decode_heartbeat(&Frame::data(0x701, &[0x7F])), Some(Ok((node(1), NmtState::PreOperational))));
        assert_eq!(decode_heartbeat(&Frame::data(0x701, &[0x06])), Some(Err(HeartbeatError::State(6))));
        assert_eq!(decode_heartbeat(&Frame::data(0x701, &[5, 0])), Some(Err(HeartbeatError::Length(2))));
        assert_eq!(decode_heartbeat(&Frame::data(0x700, &[5])), None, "node 0 is no node");
        assert_eq!(decode_heartbeat(&Frame::data(0x581, &[5])), None);
        assert_eq!(decode_heartbeat(&Frame::remote(0x701, 1)), None);
        assert_eq!(NmtState::Stopped.heartbeat(node(2)), Frame::data(0x702, &[4]));
    }

    #[test]
    fn the_consumer_reports_boot_up_state_changes_and_one_loss() {
        let mut c = HeartbeatConsumer::new(node(1), 300_000_000);
        assert_eq!(c.poll(10_000_000_000), None, "never heard: not lost");
        assert_eq!(c.on_heartbeat(NmtState::BootUp, 0), Some(HeartbeatEvent::BootUp));
        assert_eq!(
            c.on_heartbeat(NmtState::PreOperational, 100),
            Some(HeartbeatEvent::State(NmtState::PreOperational))
        );
        assert_eq!(c.on_heartbeat(NmtState::PreOperational, 100_000_000), None);
        assert_eq!(c.poll(400_000_000), None, "300 ms after");
        assert_eq!(c.deadline_ns(), Some(400_000_001));
        assert_eq!(c.poll(400_000_001), Some(HeartbeatEvent::Lost { silent_ns: 300_000_001 }));
        assert!(c.is_lost());
        assert_eq!(c.poll(900_000_000), None, "once");
        assert_eq!(c.on_heartbeat(NmtState::PreOperational, 1_000_000_000), None);
        assert!(!c.is_lost());
    }

    #[test]
    fn the_producer_beats_every_period_from_the_first_call_without_bursts() {
        let mut p = HeartbeatProducer::new(node(127), 50_000_000);
        let op = NmtState::Operational;
        assert_eq!(p.deadline_ns(), 0);
        assert_eq!(p.poll(op, 1_000), Some(Frame::data(0x77F, &[0x05])), "CiA 301: 0x700 + id, the state");
        assert_eq!(p.poll(op, 49_000_000), None);
        assert_eq!(p.deadline_ns(), 50_001_000);
        assert!(p.poll(op, 50_001_000).is_some());
        // A loop that slept 400 ms sends one, not eight.
        assert!(p.poll(op, 450_000_000).is_some());
        assert_eq!(p.poll(op, 460_000_000), None);
        assert_eq!(p.deadline_ns(), 500_000_000);
    }
}
