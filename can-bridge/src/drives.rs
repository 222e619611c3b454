//! The drives a bridge config names, built: one [`MotorDriver`] per ODrive axis or
//! CiA 402 node, or one for both wheels on a ZLAC8015D, and the seat of each wheel.

use crate::bridge::Seats;
use crate::canopen::{NodeId, Object};
use crate::cia402_driver::{default_mappings, Cia402Driver, Cia402Params, DriveWatch};
use crate::config::{BridgeConfig, DriveKind, WheelConfig};
use crate::driver::{MotorDriver, OdriveAxis, OdriveTiming};

/// The ZLAC8015D's synchronous update of both motors (0x200F = 1).
pub const ZLAC_SYNC_UPDATE: Object = Object::new(0x200F, 0);

/// The CiA 402 driver of one node, as `cfg` sets it up (`channels` 1 or 2).
pub fn cia402_params(cfg: &BridgeConfig, wheel: &WheelConfig, channels: u8) -> Cia402Params {
    let node = NodeId::new(wheel.node_id).expect("a checked CANopen node id");
    let co = &cfg.canopen;
    let (mut rpdo, mut tpdos) = default_mappings(node, channels);
    let n = u16::from(node.get());
    rpdo.cob_id = co.rpdo_cob_base + n;
    for (t, base) in tpdos.iter_mut().zip(&co.tpdo_cob_bases) {
        t.cob_id = base + n;
    }
    let extra_writes = if channels == 2 { vec![(ZLAC_SYNC_UPDATE, 1u16.to_le_bytes().to_vec())] } else { Vec::new() };
    Cia402Params {
        node,
        channels,
        counts_per_turn: wheel.counts_per_turn,
        velocity_unit: wheel.velocity_unit,
        actual_velocity_unit: wheel.actual_velocity_unit,
        heartbeat_period_ns: cfg.heartbeat_period_ns,
        startup_timeout_ns: cfg.startup_timeout_ns,
        sdo_timeout_ns: co.sdo_timeout_ns,
        sdo_attempts: co.sdo_attempts,
        mode: co.mode,
        quick_stop_option: co.quick_stop_option,
        rpdo,
        tpdos,
        tpdo_event_timer_ms: co.tpdo_event_timer_ms,
        extra_writes,
        watch: wheel.heartbeat_consumer.then(|| DriveWatch {
            master: NodeId::new(co.master_node_id).expect("a checked CANopen node id"),
            consumer_time_ms: co.consumer_time_ms,
            abort_option: co.abort_connection_option,
        }),
        rpdo_deadline_ms: co.rpdo_deadline_ms,
    }
}

/// The drivers of `cfg`'s wheels and where each wheel sits on them.
pub fn drivers(cfg: &BridgeConfig) -> (Vec<Box<dyn MotorDriver>>, Seats) {
    let one = Seats { right: (0, 0), left: (1, 0) };
    match cfg.drive() {
        DriveKind::Odrive => {
            let t = OdriveTiming {
                heartbeat_period_ns: cfg.heartbeat_period_ns,
                startup_timeout_ns: cfg.startup_timeout_ns,
            };
            let d: Vec<Box<dyn MotorDriver>> =
                vec![Box::new(OdriveAxis::new(cfg.right.node_id, t)), Box::new(OdriveAxis::new(cfg.left.node_id, t))];
            (d, one)
        }
        DriveKind::Cia402 => {
            let d: Vec<Box<dyn MotorDriver>> = [&cfg.right, &cfg.left]
                .into_iter()
                .map(|w| Box::new(Cia402Driver::new(cia402_params(cfg, w, 1))) as Box<dyn MotorDriver>)
                .collect();
            (d, one)
        }
        DriveKind::Zlac8015d => {
            // Channel 1 is axis 0 (sub-index 1), channel 2 axis 1; both motors' units
            // are the right wheel's line (checked equal).
            let d: Vec<Box<dyn MotorDriver>> = vec![Box::new(Cia402Driver::new(cia402_params(cfg, &cfg.right, 2)))];
            let seat = |w: &WheelConfig| (0, usize::from(w.channel - 1));
            (d, Seats { right: seat(&cfg.right), left: seat(&cfg.left) })
        }
    }
}
