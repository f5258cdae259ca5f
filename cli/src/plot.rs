//! Voltage plots like the paper's figures: every observed bus voltage against time, with the
//! recovery envelope after the fault is cleared.

use std::path::Path;

use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The voltage recovery envelope: piecewise-constant minimum voltage after fault clearing.
#[derive(Debug, Clone)]
pub struct Envelope {
    /// `(from time, level)` steps, in time order; each level holds until the next step.
    pub steps: Vec<(f64, f64)>,
}

impl Envelope {
    /// The reference environment's envelope: 0.7 / 0.8 / 0.9 / 0.95 pu until 0.33 / 0.5 / 1.5 s
    /// after clearing, 0.95 pu from then on.
    pub fn reference(t_clear: f64) -> Envelope {
        Envelope {
            steps: vec![
                (t_clear, 0.7),
                (t_clear + 0.33, 0.8),
                (t_clear + 0.5, 0.9),
                (t_clear + 1.5, 0.95),
            ],
        }
    }
}

impl Envelope {
    /// The envelope of an environment's reward: its levels from clearing on, then the final
    /// level.
    pub fn from_reward(t_clear: f64, r: &sim_core::env::RewardConfig) -> Envelope {
        let mut steps = Vec::new();
        let mut from = t_clear;
        for e in &r.envelope {
            steps.push((from, e[1]));
            from = t_clear + e[0];
        }
        steps.push((from, r.final_level_pu));
        Envelope { steps }
    }
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to be valid.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Draws the voltage magnitudes `vm` (row-major: `times.len()` rows of `n` buses) of the buses
/// `observed` into a PNG.
pub fn plot_voltages(
    path: &Path,
    times: &[f64],
    vm: &[f32],
    n: usize,
    observed: &[usize],
    envelope: Option<&Envelope>,
    title: &str,
) -> anyhow::Result<()> {
    register_font();
    let t_end = times.last().copied().unwrap_or(1.0).max(1e-3);
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, 0.0..1.2)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("voltage (pu)")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for (k, &i) in observed.iter().enumerate() {
        let color = Palette99::pick(k).mix(0.6);
        let series = times
            .iter()
            .enumerate()
            .map(|(s, &t)| (t, f64::from(vm[s * n + i]).min(1.2)));
        chart
            .draw_series(LineSeries::new(series, color.stroke_width(1)))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    if let Some(env) = envelope {
        let mut pts = Vec::new();
        for (k, &(t0, level)) in env.steps.iter().enumerate() {
            let t1 = env.steps.get(k + 1).map_or(t_end, |s| s.0);
            pts.push((t0, level));
            pts.push((t1.min(t_end), level));
        }
        let dashed = pts
            .windows(2)
            .enumerate()
            .filter(|(k, _)| k % 2 == 0)
            .map(|(_, w)| (w[0], w[1]));
        for (a, b) in dashed {
            chart
                .draw_series(DashedLineSeries::new([a, b], 8, 5, BLACK.stroke_width(2)))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        chart
            .draw_series(LineSeries::new(pts, BLACK.mix(0.5).stroke_width(1)))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
