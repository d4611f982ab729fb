use steadytip_models::kinematics::*;
use steadytip_models::{Sensing, SensingConfig};
use steadytip_sim::{scenarios, Instrument, SimConfig};
fn main() {
    let mut t = scenarios::load("hold").unwrap();
    t.insert("seed".into(), toml::Value::Integer(1));
    let mut cfg: SimConfig = toml::Value::Table(t).try_into().unwrap();
    cfg.imu.noise.enabled = false;
    cfg.imu.bias_scale.enabled = false;
    cfg.imu.cross_axis.enabled = false;
    cfg.imu.nonlinearity.enabled = false;
    cfg.imu.misalignment.enabled = false;
    cfg.imu.mag_iron.enabled = false;
    let mut inst = Instrument::new(&cfg).unwrap();
    let mut s = Sensing::new(&SensingConfig::default()).unwrap();
    let mut k = DifferentialKinematics::new(&KinematicsConfig { solver: KinematicsSolver::Analytic, ang_acc_mean_tau_s: 0.0, ..Default::default() }, 2000.0, "k").unwrap();
    for i in 0..4000u64 {
        let (raw, _) = inst.sample(i);
        let c = s.step(&raw);
        let o = k.step(&c.accel_mps2, &[0.0;3]).unwrap();
        let tt = i as f64 / 2000.0;
        let h = 1e-4;
        let q = |t: f64| inst.hand_pose(t).orientation;
        let w = |t: f64| (q(t - h).inverse() * q(t + h)).scaled_axis() / (2.0 * h);
        let wt = w(tt);
        let wd = (w(tt + 1e-3) - w(tt - 1e-3)) / 2e-3;
        let f = inst.specific_force_body_mps2(tt);
        if i % 400 == 0 {
            println!("{i}: cal {:?}\n   truth f chips {:?}\n   A {:?} wdot {:?} true wdot {:?} rate {:?} true {:?}", c.accel_mps2, f.iter().map(|v| [v.x, v.y, v.z]).collect::<Vec<_>>(), o.specific_force_mps2, o.ang_acc_rad_s2, wd, o.rate_rad_s, wt);
        }
    }
}
