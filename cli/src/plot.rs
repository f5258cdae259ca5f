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
    /// The envelope as a step line up to `t_end`: each level from its start to the next
    /// level's (or `t_end`).
    fn points(&self, t_end: f64) -> Vec<(f64, f64)> {
        let mut pts = Vec::with_capacity(2 * self.steps.len());
        for (k, &(t0, level)) in self.steps.iter().enumerate() {
            let t1 = self.steps.get(k + 1).map_or(t_end, |s| s.0);
            pts.push((t0, level));
            pts.push((t1.min(t_end), level));
        }
        pts
    }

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

/// A chart of this module: time or iteration against a value, on a PNG.
type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The legend box every chart here has: lower right, on a light background.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, font_size: u32) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", font_size))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to be valid.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Highest voltage a plot shows, pu: anything above (a diverging run) is drawn at this level
/// and the caption says how many points were.
const PLOT_CEILING_PU: f64 = 1.5;

/// What a plot had to do to fit the data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotReport {
    /// Top of the voltage axis, pu.
    pub y_max: f64,
    /// Points above [`PLOT_CEILING_PU`], drawn at it.
    pub clipped_points: usize,
}

/// Draws the voltage magnitudes `vm` (row-major: `times.len()` rows of `n` buses) of the buses
/// `observed` into a PNG. The voltage axis reaches the highest value (at least 1.2 pu, at most
/// 1.5 pu); points above 1.5 pu are drawn at it and counted in the caption.
pub fn plot_voltages(
    path: &Path,
    times: &[f64],
    vm: &[f32],
    n: usize,
    observed: &[usize],
    envelope: Option<&Envelope>,
    title: &str,
) -> anyhow::Result<PlotReport> {
    register_font();
    let t_end = times.last().copied().unwrap_or(1.0).max(1e-3);
    let value = |s: usize, i: usize| f64::from(vm[s * n + i]);
    let highest = (0..times.len())
        .flat_map(|s| observed.iter().map(move |&i| (s, i)))
        .map(|(s, i)| value(s, i))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let y_max = ((highest / 0.05).ceil() * 0.05).clamp(1.2, PLOT_CEILING_PU);
    let clipped_points = (0..times.len())
        .flat_map(|s| observed.iter().map(move |&i| (s, i)))
        .filter(|&(s, i)| !(value(s, i) <= PLOT_CEILING_PU))
        .count();
    let caption = if clipped_points > 0 {
        format!("{title} ({clipped_points} points above {PLOT_CEILING_PU} pu drawn at it)")
    } else {
        title.to_string()
    };
    render_png(path, (1200, 700), |root| {
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, 0.0..y_max)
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
            let series = times.iter().enumerate().map(|(s, &t)| {
                let v = value(s, i);
                (
                    t,
                    if v <= PLOT_CEILING_PU {
                        v
                    } else {
                        PLOT_CEILING_PU
                    },
                )
            });
            let drawn = chart
                .draw_series(LineSeries::new(series, color.stroke_width(1)))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            if k == 0 {
                drawn
                    .label(format!("bus voltages ({} buses)", observed.len()))
                    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
            }
        }
        if let Some(env) = envelope {
            let pts = env.points(t_end);
            let dashed = pts
                .windows(2)
                .enumerate()
                .filter(|(k, _)| k % 2 == 0)
                .map(|(_, w)| (w[0], w[1]));
            for (k, (a, b)) in dashed.enumerate() {
                let drawn = chart
                    .draw_series(DashedLineSeries::new([a, b], 8, 5, BLACK.stroke_width(2)))
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                if k == 0 {
                    drawn
                        .label("recovery envelope (minimum voltage after clearing)")
                        .legend(|(x, y)| {
                            PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2))
                        });
                }
            }
            chart
                .draw_series(LineSeries::new(pts, BLACK.mix(0.5).stroke_width(1)))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        draw_legend(&mut chart, 16)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(PlotReport {
            y_max,
            clipped_points,
        })
    })
}

/// One iteration of a training run, as `metrics.jsonl` has it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainingPoint {
    /// Iterations completed (0: the starting policy).
    pub iteration: u64,
    /// Mean reward of the iteration's perturbed policies (absent for the start).
    pub directions_mean: Option<f64>,
    /// The current policy's mean reward over the training scenarios, where evaluated.
    pub eval_reward: Option<f64>,
    /// Its failed training scenarios, where evaluated.
    pub eval_failed: Option<u64>,
}

impl TrainingPoint {
    /// Reads the points of a `metrics.jsonl` (lines that are not JSON objects with an
    /// iteration are skipped).
    pub fn read_jsonl(text: &str) -> Vec<TrainingPoint> {
        text.lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter_map(|m| {
                Some(TrainingPoint {
                    iteration: m["iteration"].as_u64()?,
                    directions_mean: m["mean_reward"].as_f64(),
                    eval_reward: m["eval_reward"].as_f64(),
                    eval_failed: m["eval_failed"].as_u64(),
                })
            })
            .collect()
    }
}

/// Draws a training curve into a PNG: the reward of the policy (evaluated on every training
/// scenario) and the mean reward of each iteration's perturbed policies against the
/// iteration, and below it the failed training scenarios.
pub fn plot_training(path: &Path, points: &[TrainingPoint], title: &str) -> anyhow::Result<()> {
    register_font();
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{e}");
    let last = points.iter().map(|p| p.iteration).max().unwrap_or(1).max(1);
    let rewards: Vec<f64> = points
        .iter()
        .flat_map(|p| [p.directions_mean, p.eval_reward])
        .flatten()
        .filter(|r| r.is_finite())
        .collect();
    let (lo, hi) = rewards
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| {
            (a.min(r), b.max(r))
        });
    let (lo, hi) = if lo.is_finite() {
        let pad = ((hi - lo) * 0.08).max(1.0);
        (lo - pad, hi + pad)
    } else {
        (-1.0, 1.0)
    };
    let failed_max = points
        .iter()
        .filter_map(|p| p.eval_failed)
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    render_png(path, (1200, 800), |root| {
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| err(&e))?;
        let (top, bottom) = root.split_vertically(500);
        let mut chart = ChartBuilder::on(&top)
            .margin(15)
            .x_label_area_size(35)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..last as f64, lo..hi)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .y_desc("mean reward")
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(|e| err(&e))?;
        let directions: Vec<(f64, f64)> = points
            .iter()
            .filter_map(|p| Some((p.iteration as f64, p.directions_mean?)))
            .collect();
        chart
            .draw_series(LineSeries::new(directions, BLUE.mix(0.5).stroke_width(1)))
            .map_err(|e| err(&e))?
            .label("perturbed policies of the iteration (mean)")
            .legend(|(x, y)| {
                PathElement::new([(x, y), (x + 20, y)], BLUE.mix(0.5).stroke_width(2))
            });
        let evals: Vec<(f64, f64)> = points
            .iter()
            .filter_map(|p| Some((p.iteration as f64, p.eval_reward?)))
            .collect();
        chart
            .draw_series(LineSeries::new(evals.clone(), RED.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label("policy on the training scenarios")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
        chart
            .draw_series(evals.iter().map(|&p| Circle::new(p, 3, RED.filled())))
            .map_err(|e| err(&e))?;
        draw_legend(&mut chart, 16)?;
        let mut lower = ChartBuilder::on(&bottom)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..last as f64, 0.0..failed_max * 1.1)
            .map_err(|e| err(&e))?;
        lower
            .configure_mesh()
            .x_desc("iteration")
            .y_desc("failed scenarios")
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(|e| err(&e))?;
        let failed: Vec<(f64, f64)> = points
            .iter()
            .filter_map(|p| Some((p.iteration as f64, p.eval_failed? as f64)))
            .collect();
        lower
            .draw_series(LineSeries::new(failed.clone(), BLACK.stroke_width(2)))
            .map_err(|e| err(&e))?;
        lower
            .draw_series(failed.iter().map(|&p| Circle::new(p, 3, BLACK.filled())))
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
        Ok(())
    })
}

/// One line of a [`plot_series`] chart.
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// The line.
    pub points: Vec<(f64, f64)>,
    /// A shaded band around it: `(x, low, high)`.
    pub band: Vec<(f64, f64, f64)>,
    /// Draw a marker at every point.
    pub markers: bool,
    /// Dashed (for references such as a fixed criterion).
    pub dashed: bool,
}

/// A line chart of several series with a legend (colors from one palette, bands shaded in
/// the line's color). Non-finite points are left out.
pub fn plot_series(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series],
) -> anyhow::Result<()> {
    register_font();
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{e}");
    let finite = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite();
    let xs = series
        .iter()
        .flat_map(|s| s.points.iter().filter(|p| finite(p)).map(|p| p.0));
    let ys = series.iter().flat_map(|s| {
        s.points.iter().filter(|p| finite(p)).map(|p| p.1).chain(
            s.band
                .iter()
                .flat_map(|b| [b.1, b.2])
                .filter(|v| v.is_finite()),
        )
    });
    let range = |it: &mut dyn Iterator<Item = f64>| {
        it.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        })
    };
    let (x0, x1) = range(&mut xs.into_iter());
    let (y0, y1) = range(&mut ys.into_iter());
    let (x0, x1) = if x0 < x1 { (x0, x1) } else { (0.0, 1.0) };
    let pad = ((y1 - y0) * 0.06).max(1e-6);
    let (y0, y1) = if y0 <= y1 {
        (y0 - pad, y1 + pad)
    } else {
        (0.0, 1.0)
    };
    render_png(path, (1200, 700), |root| {
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(|e| err(&e))?;
        for (k, s) in series.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            if !s.band.is_empty() {
                let upper = s.band.iter().map(|b| (b.0, b.2));
                let lower = s.band.iter().rev().map(|b| (b.0, b.1));
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        upper.chain(lower).collect::<Vec<_>>(),
                        color.mix(0.18).filled(),
                    )))
                    .map_err(|e| err(&e))?;
            }
            let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| finite(p)).collect();
            let style = color.stroke_width(2);
            let drawn = if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts.clone(), 8, 5, style))
                    .map_err(|e| err(&e))?
            } else {
                chart
                    .draw_series(LineSeries::new(pts.clone(), style))
                    .map_err(|e| err(&e))?
            };
            drawn.label(s.name.clone()).legend(move |(x, y)| {
                PathElement::new([(x, y), (x + 20, y)], color.stroke_width(3))
            });
            if s.markers {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))
                    .map_err(|e| err(&e))?;
            }
        }
        draw_legend(&mut chart, 15)?;
        root.present().map_err(|e| err(&e))?;
        Ok(())
    })
}

/// One panel of [`plot_voltage_panels`].
#[derive(Debug, Clone)]
pub struct VoltagePanel {
    /// Its caption.
    pub title: String,
    /// Times, s.
    pub times: Vec<f64>,
    /// `voltages[k][b]`: the voltage of bus `b` at `times[k]`, pu.
    pub voltages: Vec<Vec<f64>>,
}

/// Observed voltages of one episode under several controllers, one panel each, with the
/// recovery envelope.
pub fn plot_voltage_panels(
    path: &Path,
    title: &str,
    panels: &[VoltagePanel],
    envelope: Option<&Envelope>,
) -> anyhow::Result<()> {
    register_font();
    let cols = 2usize.min(panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    let (width, height) = (700 * cols as u32, 420 * rows as u32 + 40);
    render_png(path, (width, height), |root| {
        draw_voltage_panels(root, (rows, cols), title, panels, envelope)
    })
}

/// Draws a figure of `size` pixels with `draw` and writes it to `path` as a PNG, compactly
/// (see [`encode_png`]).
fn render_png<R>(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> anyhow::Result<R>,
) -> anyhow::Result<R> {
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    let drawn = draw(BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area())?;
    // Encoded in memory first: a failed encoding leaves no empty file behind.
    let mut png_bytes = Vec::new();
    encode_png(&mut png_bytes, &pixels, size)
        .map_err(|e| anyhow::anyhow!("cannot encode {}: {e}", path.display()))?;
    std::fs::write(path, png_bytes)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    Ok(drawn)
}

/// Encodes RGB `pixels` of `(width, height)` as an 8-bit palette PNG at the best compression:
/// a third of the bytes before deflate, and runs of one index compress far better than RGB
/// triples (the two-core report's 9-panel voltage figure: 1.8 MB as RGB at the same
/// compression, 0.75 MB so).
/// See [`palette_of`] for the palette.
fn encode_png(
    out: impl std::io::Write,
    pixels: &[u8],
    (width, height): (u32, u32),
) -> Result<(), png::EncodingError> {
    let (palette, index_of) = palette_of(pixels);
    let indices: Vec<u8> = pixels
        .chunks_exact(3)
        .map(|px| index_of[&[px[0], px[1], px[2]]])
        .collect();
    let mut encoder = png::Encoder::new(out, width, height);
    encoder.set_compression(png::Compression::Best);
    encoder.set_color(png::ColorType::Indexed);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_palette(palette.concat());
    // Palette indices are labels, not intensities: predicting them from their neighbours
    // (PNG's filters) only adds noise.
    encoder.set_filter(png::FilterType::NoFilter);
    encoder.write_header()?.write_image_data(&indices)
}

/// The palette of an RGB image and every colour's index in it. A figure of at most 256
/// colours keeps them all (lossless). Antialiased lines and text blend their colours into
/// thousands more; then the palette is the 256 most frequent colours (the background, the
/// lines' and the text's own colours are usually among them, exactly) and every other colour,
/// mostly a blend a pixel wide, takes its nearest palette entry.
fn palette_of(pixels: &[u8]) -> (Vec<[u8; 3]>, std::collections::HashMap<[u8; 3], u8>) {
    let mut count = std::collections::HashMap::<[u8; 3], u64>::new();
    for px in pixels.chunks_exact(3) {
        *count.entry([px[0], px[1], px[2]]).or_default() += 1;
    }
    let mut by_frequency: Vec<([u8; 3], u64)> = count.into_iter().collect();
    // Most frequent first, ties by colour: the same image always gets the same palette.
    by_frequency.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let palette: Vec<[u8; 3]> = by_frequency.iter().take(256).map(|c| c.0).collect();
    let distance = |a: &[u8; 3], b: &[u8; 3]| -> i32 {
        (0..3)
            .map(|k| (i32::from(a[k]) - i32::from(b[k])).pow(2))
            .sum()
    };
    let index_of = by_frequency
        .iter()
        .enumerate()
        .map(|(k, (rgb, _))| {
            let index = if k < palette.len() {
                k
            } else {
                (0..palette.len())
                    .min_by_key(|&p| distance(rgb, &palette[p]))
                    .expect("the palette is full here")
            };
            (*rgb, index as u8)
        })
        .collect();
    (palette, index_of)
}

/// Draws [`plot_voltage_panels`]' figure on `root`, panels on a grid of `(rows, cols)`.
fn draw_voltage_panels(
    root: DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    (rows, cols): (usize, usize),
    title: &str,
    panels: &[VoltagePanel],
    envelope: Option<&Envelope>,
) -> anyhow::Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{e}");
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 24))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((rows, cols));
    let t_end = panels
        .iter()
        .flat_map(|p| p.times.last().copied())
        .fold(1.0f64, f64::max);
    for (
        VoltagePanel {
            title: name,
            times,
            voltages: volts,
        },
        area,
    ) in panels.iter().zip(areas)
    {
        let mut chart = ChartBuilder::on(&area)
            .caption(name, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..t_end, 0.0..1.2)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("voltage (pu)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| err(&e))?;
        let n_bus = volts.first().map_or(0, Vec::len);
        for b in 0..n_bus {
            // One opaque colour for every bus: the panel reads as the band of voltages
            // against the envelope.
            let color = RGBColor(31, 90, 160);
            let line = times
                .iter()
                .zip(volts)
                .map(|(&t, v)| (t, v[b].clamp(0.0, 1.2)));
            chart
                .draw_series(LineSeries::new(line, color.stroke_width(1)))
                .map_err(|e| err(&e))?;
        }
        if let Some(env) = envelope {
            chart
                .draw_series(DashedLineSeries::new(
                    env.points(t_end),
                    8,
                    5,
                    BLACK.stroke_width(2),
                ))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes a PNG to RGB pixels.
    fn decode_rgb(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut decoder = png::Decoder::new(bytes);
        decoder.set_transformations(png::Transformations::EXPAND);
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    #[test]
    fn a_figure_of_few_colours_is_encoded_losslessly() {
        // 40 x 10 pixels of 200 distinct colours.
        let pixels: Vec<u8> = (0..400u32)
            .flat_map(|k| [(k % 200) as u8, 7, (k % 200 / 2) as u8])
            .collect();
        let mut png_bytes = Vec::new();
        encode_png(&mut png_bytes, &pixels, (40, 10)).unwrap();
        assert_eq!(decode_rgb(&png_bytes), (40, 10, pixels));
    }

    #[test]
    fn the_palette_keeps_256_colours_exactly_and_breaks_ties_by_colour() {
        // 257 colours, each once: the palette is full at 256, and of the equally frequent
        // colours the greatest, (0, 1, 0), is the one left out (ties go by colour).
        let mut pixels: Vec<u8> = (0..256u32).flat_map(|k| [0, 0, k as u8]).collect();
        pixels.extend([0, 1, 0]);
        let (palette, index_of) = palette_of(&pixels);
        assert_eq!(palette.len(), 256);
        assert!(!palette.contains(&[0, 1, 0]));
        // Its nearest kept colour is black, (0, 0, 0), at distance 1.
        assert_eq!(palette[index_of[&[0, 1, 0]] as usize], [0, 0, 0]);
        // With the 257th colour gone, all 256 are kept: lossless.
        let (palette, _) = palette_of(&pixels[..3 * 256]);
        assert_eq!(palette.len(), 256);
        let mut png_bytes = Vec::new();
        encode_png(&mut png_bytes, &pixels[..3 * 256], (16, 16)).unwrap();
        assert_eq!(decode_rgb(&png_bytes).2, &pixels[..3 * 256]);
    }

    #[test]
    fn a_figure_of_many_colours_keeps_its_frequent_ones_and_maps_the_rest_to_the_nearest() {
        // White background, then the 255 grey levels 0, 1, ..., 254 twice each and 46 reds
        // once each: 302 colours, of which the 46 reds are the rarest.
        let mut pixels = vec![255u8; 3 * 1000];
        let mut put = |at: usize, rgb: [u8; 3]| pixels[3 * at..3 * at + 3].copy_from_slice(&rgb);
        for g in 0..255u8 {
            put(2 * g as usize, [g, g, g]);
            put(2 * g as usize + 1, [g, g, g]);
        }
        for r in 0..46u8 {
            put(600 + r as usize, [200 + r, 0, 0]);
        }
        let (palette, index_of) = palette_of(&pixels);
        assert_eq!(palette.len(), 256);
        assert_eq!(
            palette[0],
            [255, 255, 255],
            "the most frequent colour comes first"
        );
        for g in 0..255u8 {
            assert_eq!(palette[index_of[&[g, g, g]] as usize], [g, g, g]);
        }
        // Every red is rare: it takes the grey nearest to it, (200+r)^2 + 0 + 0 against
        // the grey g: (200+r-g)^2 + 2 g^2, least at g = (200+r)/3.
        let nearest = |r: u8| {
            let g = (200 + u32::from(r) + 1) / 3;
            [g as u8; 3]
        };
        for r in [0u8, 10, 45] {
            assert_eq!(palette[index_of[&[200 + r, 0, 0]] as usize], nearest(r));
        }
        let mut png_bytes = Vec::new();
        encode_png(&mut png_bytes, &pixels, (100, 10)).unwrap();
        let (_, _, decoded) = decode_rgb(&png_bytes);
        assert_eq!(&decoded[3 * 600..3 * 601], &nearest(0));
        assert_eq!(&decoded[..3 * 510], &pixels[..3 * 510]);
    }

    #[test]
    fn out_of_range_voltages_stay_visible_and_are_reported() {
        let dir = std::env::temp_dir().join(format!("fidvr-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let times = [0.0, 1.0, 2.0];
        // Two buses: one rising to 1.32 pu (the axis grows to 1.35), one diverging to 3 pu
        // at one point and NaN at another (both drawn at the 1.5 pu ceiling and counted).
        let high = [1.0f32, 1.0, 1.1, 1.32, 1.0, 1.0];
        let r = plot_voltages(&dir.join("a.png"), &times, &high, 2, &[0, 1], None, "t").unwrap();
        assert_eq!(
            r,
            PlotReport {
                y_max: 1.35,
                clipped_points: 0
            }
        );
        let wild = [1.0f32, 1.0, 3.0, 1.0, f32::NAN, 1.0];
        let r = plot_voltages(&dir.join("b.png"), &times, &wild, 2, &[0, 1], None, "t").unwrap();
        assert_eq!(
            r,
            PlotReport {
                y_max: 1.5,
                clipped_points: 2
            }
        );
        // Normal voltages keep the usual 1.2 pu axis.
        let calm = [1.0f32, 0.9, 0.5, 0.7, 1.0, 1.05];
        let env = Envelope::reference(1.0);
        let r = plot_voltages(
            &dir.join("c.png"),
            &times,
            &calm,
            2,
            &[0, 1],
            Some(&env),
            "t",
        )
        .unwrap();
        assert_eq!(
            r,
            PlotReport {
                y_max: 1.2,
                clipped_points: 0
            }
        );
        assert!(std::fs::metadata(dir.join("c.png")).unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_training_curve_reads_metrics_and_draws() {
        let jsonl = r#"{"iteration":0,"eval_reward":-7100.5,"eval_failed":6,"episodes":36}
{"iteration":1,"mean_reward":-7050.0,"max_reward":-6000.0,"episodes":100}
not json
{"iteration":2,"mean_reward":-6900.0,"eval_reward":-6800.0,"eval_failed":5,"episodes":200}"#;
        let points = TrainingPoint::read_jsonl(jsonl);
        assert_eq!(points.len(), 3);
        assert_eq!(points[0].eval_failed, Some(6));
        assert_eq!(points[1].directions_mean, Some(-7050.0));
        assert_eq!(points[1].eval_reward, None);
        let dir = std::env::temp_dir().join(format!("fidvr-train-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("training.png");
        plot_training(&png, &points, "ars").unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        let series = [
            Series {
                name: "a".into(),
                points: vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)],
                band: vec![(0.0, 0.5, 1.5), (2.0, 2.0, 4.0)],
                markers: true,
                dashed: false,
            },
            Series {
                name: "b".into(),
                points: vec![(0.0, 2.0), (2.0, 2.0)],
                dashed: true,
                ..Default::default()
            },
        ];
        let lines = dir.join("lines.png");
        plot_series(&lines, "t", "x", "y", &series).unwrap();
        assert!(std::fs::metadata(&lines).unwrap().len() > 1000);
        let panel = |title: &str, v: Vec<Vec<f64>>| VoltagePanel {
            title: title.into(),
            times: vec![0.0, 1.0],
            voltages: v,
        };
        let panels = vec![
            panel("one", vec![vec![1.0, 0.9], vec![0.5, 0.6]]),
            panel("two", vec![vec![1.0, 0.9], vec![0.95, 0.97]]),
        ];
        let grid = dir.join("grid.png");
        plot_voltage_panels(&grid, "t", &panels, Some(&Envelope::reference(0.5))).unwrap();
        assert!(std::fs::metadata(&grid).unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).ok();
    }
}
