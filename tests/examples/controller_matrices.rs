//! Prints the discrete state-space matrices the control loop runs for a controller file
//! at a rate, and the rig's scalings, as one JSON object (for peers written in other
//! languages, e.g. `bench/loop_peer_python.py`): `x' = A x + B [y; e]`,
//! `u = C x + D [y; e]`, the realization of `Controller::discrete_at(rate)` that
//! `sea_driver::control_law::ControlLaw::of` uses.
//!
//! `cargo run --release -p sea-acceptance --example controller_matrices -- CONTROLLER.toml [RATE_HZ]`

use sea_rig::Rig;
use sea_synth::controller::Controller;

fn rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: controller_matrices CONTROLLER.toml [RATE_HZ]"))?;
    let rig = Rig::default();
    let rate: f64 = args.next().map_or(Ok(rig.rate_hz), |s| s.parse())?;
    let c = Controller::from_file(std::path::Path::new(&path))?;
    let ss = c.discrete_at(rate).realize()?;
    let p = &rig.plant;
    let out = serde_json::json!({
        "controller": c.name,
        "rate_hz": rate,
        "zd_ratio": c.zd_ratio,
        "a": rows(&ss.a),
        "b": rows(&ss.b),
        "c": rows(&ss.c),
        "d": rows(&ss.d),
        "rig": {
            "ks_nm_per_rad": p.ks_nm_per_rad,
            "omega_max_rad_s": p.omega_max_rad_s,
            "gear_ratio": p.gear_ratio,
            "winch_radius_m": p.winch_radius_m,
            "increments_per_rev": rig.increments_per_rev,
            "direction": rig.direction,
            "drive_id": rig.drive_id,
            "encoder_id": rig.encoder_id,
        },
    });
    println!("{out}");
    Ok(())
}
