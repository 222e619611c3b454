//! `pure-pursuit`: a control law of the user's own, as the rig's controller.
//!
//! ```sh
//! cargo build --release -p pure-pursuit
//! rig sim --controller-cmd 'target/release/pure-pursuit --lookahead-s 0.1'
//! ```
//!
//! The law pursues a point Q `ahead_m` in front of the wheel axle: it steers Q to where
//! the reference robot's Q will be `lookahead_s` from now (the chord of its arc at
//! constant v_r, ω_r, exact on a circle or a line), with the velocity that carries it
//! there in that time. Q's velocity in the robot frame is (v, l ω) for l = `ahead_m`,
//! which inverts to v = e_x / T, ω = e_y / (l T) for the target's offset (e_x, e_y) in
//! the robot frame; the wheels follow from eq. (3) with the scenario's nominal r and
//! R. A point ahead of the axle makes the heading follow (its internal dynamics are
//! stable driving forwards; pursuing P itself, d behind the axle, they are not), so P,
//! rigidly behind Q, tracks too. The rig's verdict judges P, as for every law.

use clap::Parser;
use controller::law::StepOutput;
use controller::reference::RefSample;
use controller::ControlLaw;
use kinematics::{Pose, WheelSpeeds};

#[derive(Debug, Parser)]
#[command(version, about = "Pursuit of a lookahead point of the reference, as the rig's controller")]
struct Args {
    /// How far ahead on the reference the pursued point is (s).
    #[arg(long, default_value_t = 0.1)]
    lookahead_s: f64,
    /// How far in front of the wheel axle the pursued point Q is (m).
    #[arg(long, default_value_t = 0.3)]
    ahead_m: f64,
}

struct Pursuit {
    lookahead_s: f64,
    ahead_m: f64,
    p_offset_m: f64,
    /// 1/r and R/r of the nominal robot.
    b: [f64; 2],
}

impl Pursuit {
    /// Q of a pose of P: d + l in front of it, along the heading.
    fn q_of(&self, p: &Pose) -> (f64, f64) {
        let l = self.p_offset_m + self.ahead_m;
        (p.x_m + l * p.theta_rad.cos(), p.y_m + l * p.theta_rad.sin())
    }

    /// Where the reference robot's Q is `lookahead_s` after `r`, at its speeds then.
    fn target(&self, r: &RefSample) -> (f64, f64) {
        let (v, w, t) = (r.v_m_s, r.omega_rad_s, self.lookahead_s);
        // Q's velocity, (v, l ω) in the robot frame: its speed and direction.
        let l = self.ahead_m;
        let speed = v.hypot(l * w);
        let dir = r.pose.theta_rad + (l * w).atan2(v);
        let half = w * t / 2.0;
        let chord = if half.abs() < 1e-9 { speed * t } else { speed * t * half.sin() / half };
        let (qx, qy) = self.q_of(&r.pose);
        (qx + chord * (dir + half).cos(), qy + chord * (dir + half).sin())
    }
}

impl ControlLaw for Pursuit {
    fn step(&mut self, pose: &Pose, r: &RefSample, _dt_s: f64) -> StepOutput {
        let (tx, ty) = self.target(r);
        let (qx, qy) = self.q_of(pose);
        let (s, c) = pose.theta_rad.sin_cos();
        let (dx, dy) = (tx - qx, ty - qy);
        let (ex, ey) = (c * dx + s * dy, -s * dx + c * dy);
        let t = self.lookahead_s;
        let v = ex / t;
        let omega = ey / (self.ahead_m * t);
        let wheels = WheelSpeeds {
            right_rad_s: self.b[0] * v + self.b[1] * omega,
            left_rad_s: self.b[0] * v - self.b[1] * omega,
        };
        StepOutput { v_m_s: v, omega_rad_s: omega, wheels, ..Default::default() }
    }
}

/// The scenario's `controller.p_offset_m` and nominal geometry (`[controller.kanayama]`).
fn geometry(text: &str) -> anyhow::Result<(f64, f64, f64)> {
    let v: toml::Value = toml::from_str(text)?;
    let get = |path: &[&str]| -> anyhow::Result<f64> {
        let mut at = &v;
        for k in path {
            at = at.get(k).ok_or_else(|| anyhow::anyhow!("the scenario has no {}", path.join(".")))?;
        }
        at.as_float().ok_or_else(|| anyhow::anyhow!("{} is not a number", path.join(".")))
    };
    Ok((
        get(&["controller", "p_offset_m"])?,
        get(&["controller", "kanayama", "nominal_wheel_radius_m"])?,
        get(&["controller", "kanayama", "nominal_half_track_m"])?,
    ))
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args = Args::parse();
    anyhow::ensure!(args.lookahead_s > 0.0 && args.lookahead_s.is_finite(), "--lookahead-s must be > 0");
    let env = rig_node::law::LawEnv::from_env()?;
    let (p_offset_m, r, half_track) = geometry(&env.scenario_text()?)?;
    anyhow::ensure!(args.ahead_m > 0.0 && args.ahead_m.is_finite(), "--ahead-m must be > 0");
    let law =
        Pursuit { lookahead_s: args.lookahead_s, ahead_m: args.ahead_m, p_offset_m, b: [1.0 / r, half_track / r] };
    rig_node::law::run(&env, law).await
}
