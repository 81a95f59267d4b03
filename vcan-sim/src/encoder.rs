//! The handle encoder (CiA 406): the handle angle measured in micrometres of handle
//! travel (0x6004, `x = phi_h r`), with the Gaussian noise and the resolution of the rig
//! file's `[encoder] noise_um` and `resolution_um` (or `--noise` and `--quantization`),
//! and the injected glitch of its TPDO.

use sea_rig::Rig;

use sea_synth::rng::SplitMix64;

/// The measurement chain of the handle encoder.
#[derive(Debug, Clone)]
pub struct Measurement {
    noise_um: f64,
    quantization_um: f64,
    rng: SplitMix64,
}

impl Measurement {
    /// Noise of standard deviation `noise_um`, resolution `quantization_um` (up to 1: the
    /// 1 um of the position value itself), noise drawn from a generator seeded `seed`.
    pub fn new(noise_um: f64, quantization_um: f64, seed: u64) -> Self {
        Self {
            noise_um,
            quantization_um,
            rng: SplitMix64::new(seed),
        }
    }

    /// The position value 0x6004 for handle angle `phi_h`: travel in um, plus noise,
    /// rounded to the resolution, then to whole micrometres. One noise sample is drawn
    /// per call when the noise is on.
    pub fn measure(&mut self, rig: &Rig, phi_h_rad: f64) -> i32 {
        let um_per_rad = rig.plant.winch_radius_m * 1e6;
        let mut x_um = phi_h_rad * um_per_rad;
        if self.noise_um > 0.0 {
            x_um += self.noise_um * self.rng.gaussian();
        }
        if self.quantization_um > 1.0 {
            x_um = (x_um / self.quantization_um).round() * self.quantization_um;
        }
        rig.position_um(x_um / um_per_rad)
    }
}

/// An injected glitch: the encoder's TPDO reports its position off by an offset for a
/// number of SYNCs (the dictionary's 0x6004 and the hand are unchanged).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Glitch {
    um: i32,
    syncs: u32,
}

impl Glitch {
    /// `um` off for the next `syncs` SYNCs.
    pub fn new(um: i32, syncs: u32) -> Self {
        Self { um, syncs }
    }

    /// The offset added to the reported position at this SYNC, um.
    pub fn offset_um(&self) -> i32 {
        if self.syncs > 0 { self.um } else { 0 }
    }

    /// Counts one SYNC off.
    pub fn tick(&mut self) {
        self.syncs = self.syncs.saturating_sub(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clean_quantized_and_noisy_readings() {
        let rig = Rig::default();
        let phi = 0.1234; // 894.65 um
        assert_eq!(Measurement::new(0.0, 0.0, 1).measure(&rig, phi), 895);
        assert_eq!(Measurement::new(0.0, 10.0, 1).measure(&rig, phi), 890);
        let mut m = Measurement::new(5.0, 0.0, 7);
        let xs: Vec<f64> = (0..20_000)
            .map(|_| f64::from(m.measure(&rig, phi)))
            .collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!((mean - 894.65).abs() < 0.2, "mean {mean}");
        // 5 um of noise plus the 1 um rounding (variance 1/12).
        assert!((sd - (25.0f64 + 1.0 / 12.0).sqrt()).abs() < 0.15, "sd {sd}");
    }

    #[test]
    fn a_glitch_lasts_its_syncs() {
        let mut g = Glitch::new(-200, 2);
        assert_eq!(g.offset_um(), -200);
        g.tick();
        assert_eq!(g.offset_um(), -200);
        g.tick();
        assert_eq!(g.offset_um(), 0);
        g.tick();
        assert_eq!((g.offset_um(), Glitch::default().offset_um()), (0, 0));
    }
}
