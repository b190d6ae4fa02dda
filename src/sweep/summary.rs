//! A sweep's summary: per grid cell, success, held at end, settle time, pendulum, tail speed,
//! final error and swing with their spread over seeds; as a table, JSON and an SVG plot.

use super::{cell_name, JobResult, SweepError};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Mean and (sample) standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub std: f64,
}

impl Spread {
    fn of(values: &[f64]) -> Option<Spread> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = if values.len() > 1 {
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Some(Spread {
            mean,
            std: var.sqrt(),
        })
    }
}

/// One grid cell's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellSummary {
    /// The cell's label (`controller=mpc …`).
    pub cell: String,
    /// The swept flags' values.
    pub values: BTreeMap<String, String>,
    /// Jobs finished in the cell.
    pub jobs: usize,
    /// Share of episodes that succeeded (fly), or the learned model's MPC success rate (learn).
    pub success: Spread,
    /// Share held at the end.
    pub held_at_end: Spread,
    /// Settle time, s (fly): when the carried point last left the settle radius.
    pub settle_s: Option<Spread>,
    /// Largest pendulum angle of each episode, degrees (fly).
    pub pendulum_max_deg: Option<Spread>,
    /// Speed RMS over each episode's last 5 s, m/s (fly).
    pub tail_speed_rms_m_s: Option<Spread>,
    /// Final payload error, m.
    pub final_error_m: Option<Spread>,
    /// Largest swing of each episode, degrees (fly).
    pub max_swing_deg: Option<Spread>,
    /// Time from a failure to its detection, s (fly episodes with `[[faults]]`).
    pub detected_after_s: Option<Spread>,
    /// Wall time per job, s.
    pub wall_s: Spread,
}

fn number(v: &serde_json::Value, key: &str) -> Option<f64> {
    v.get(key).and_then(|x| match x {
        serde_json::Value::Bool(b) => Some(f64::from(u8::from(*b))),
        other => other.as_f64(),
    })
}

/// Per-cell figures, cells in the order their first job appears in `results` (the spec's order
/// when the caller lists them so).
pub fn summarize(results: &[&JobResult]) -> Vec<CellSummary> {
    let mut cells: Vec<(BTreeMap<String, String>, Vec<&JobResult>)> = Vec::new();
    for r in results {
        match cells.iter_mut().find(|(c, _)| *c == r.cell) {
            Some((_, v)) => v.push(r),
            None => cells.push((r.cell.clone(), vec![r])),
        }
    }
    cells
        .into_iter()
        .map(|(values, rs)| {
            let collect = |f: &dyn Fn(&JobResult) -> Option<f64>| -> Vec<f64> {
                rs.iter().filter_map(|r| f(r)).collect()
            };
            // fly: the episode summary; learn: the last iteration's MPC episodes.
            let success = collect(&|r| {
                number(&r.result, "success").or_else(|| number(&r.result, "success_rate"))
            });
            let held = collect(&|r| {
                number(&r.result, "held_at_end").or_else(|| number(&r.result, "held_at_end_rate"))
            });
            let final_error = collect(&|r| {
                number(&r.result, "final_payload_error_m").or_else(|| {
                    let e: Vec<f64> = r
                        .result
                        .get("final_errors_m")?
                        .as_array()?
                        .iter()
                        .filter_map(|x| x.as_f64())
                        .collect();
                    (!e.is_empty()).then(|| e.iter().sum::<f64>() / e.len() as f64)
                })
            });
            let swing = collect(&|r| number(&r.result, "max_swing_deg"));
            let settle = collect(&|r| number(&r.result, "settle_s"));
            let pendulum = collect(&|r| number(&r.result, "pendulum_max_deg"));
            let tail = collect(&|r| number(&r.result, "tail_speed_rms_m_s"));
            let detected = collect(&|r| number(&r.result, "detected_after_s"));
            let zero = Spread {
                mean: 0.0,
                std: 0.0,
            };
            CellSummary {
                cell: cell_name(&values),
                values,
                jobs: rs.len(),
                success: Spread::of(&success).unwrap_or(zero),
                held_at_end: Spread::of(&held).unwrap_or(zero),
                settle_s: Spread::of(&settle),
                pendulum_max_deg: Spread::of(&pendulum),
                tail_speed_rms_m_s: Spread::of(&tail),
                final_error_m: Spread::of(&final_error),
                max_swing_deg: Spread::of(&swing),
                detected_after_s: Spread::of(&detected),
                wall_s: Spread::of(&collect(&|r| Some(r.wall_s))).unwrap_or(zero),
            }
        })
        .collect()
}

/// The summary as a Markdown table: settle time first, then pendulum, tail speed, final error
/// and swing (mean ± sample standard deviation over the cell's jobs).
pub fn table(cells: &[CellSummary]) -> String {
    let detection = cells.iter().any(|c| c.detected_after_s.is_some());
    let mut out = String::from(
        "| cell | jobs | success | held at end | settle (s) | pendulum max (°) | tail speed (m/s) \
         | final error (m) | max swing (°) |",
    );
    out.push_str(if detection {
        " detection (s) |\n"
    } else {
        "\n"
    });
    out.push_str(&"|---".repeat(9 + usize::from(detection)));
    out.push_str("|\n");
    let spread = |s: &Option<Spread>, digits: usize| match s {
        Some(s) => format!("{:.d$} ± {:.d$}", s.mean, s.std, d = digits),
        None => "–".into(),
    };
    for c in cells {
        out.push_str(&format!(
            "| {} | {} | {:.0} % | {:.0} % | {} | {} | {} | {} | {} |",
            c.cell,
            c.jobs,
            100.0 * c.success.mean,
            100.0 * c.held_at_end.mean,
            spread(&c.settle_s, 2),
            spread(&c.pendulum_max_deg, 1),
            spread(&c.tail_speed_rms_m_s, 3),
            spread(&c.final_error_m, 3),
            spread(&c.max_swing_deg, 1),
        ));
        if detection {
            out.push_str(&format!(" {} |", spread(&c.detected_after_s, 2)));
        }
        out.push('\n');
    }
    out
}

/// Draws success, settle time and final error (mean ± one standard deviation over seeds) against
/// the cells as an SVG file.
pub fn plot(cells: &[CellSummary], title: &str, path: &Path) -> Result<(), SweepError> {
    use plotters::prelude::*;
    let err = |e: &dyn std::fmt::Display| SweepError::Other(format!("{}: {e}", path.display()));
    let n = cells.len().max(1);
    let width = (220 + 110 * n as u32).clamp(640, 1800);
    let root = SVGBackend::new(path, (width, 1060)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let (top, rest) = root.split_vertically(340);
    let (middle, bottom) = rest.split_vertically(340);
    let labels: Vec<String> = cells.iter().map(|c| c.cell.clone()).collect();
    let x_label = |x: &f64| -> String {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
            labels[i as usize].clone()
        } else {
            String::new()
        }
    };
    let success: Vec<Option<Spread>> = cells.iter().map(|c| Some(c.success)).collect();
    let settle: Vec<Option<Spread>> = cells.iter().map(|c| c.settle_s).collect();
    let error: Vec<Option<Spread>> = cells.iter().map(|c| c.final_error_m).collect();
    let panels = [
        (&top, "success (share of episodes)", success),
        (&middle, "settle time, s (mean ± std)", settle),
        (&bottom, "final error, m (mean ± std)", error),
    ];
    for (area, caption, values) in panels {
        let y_max = values
            .iter()
            .flatten()
            .map(|s| s.mean + s.std)
            .fold(0.0f64, f64::max)
            .max(if caption.starts_with("success") {
                1.05
            } else {
                0.01
            })
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .caption(caption, ("sans-serif", 16))
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0.0f64..y_max)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_labels(n)
            .x_label_formatter(&x_label)
            .disable_x_mesh()
            .draw()
            .map_err(|e| err(&e))?;
        let points: Vec<(f64, Spread)> = values
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.map(|s| (i as f64, s)))
            .collect();
        chart
            .draw_series(points.iter().map(|(x, s)| {
                ErrorBar::new_vertical(
                    *x,
                    (s.mean - s.std).max(0.0),
                    s.mean,
                    s.mean + s.std,
                    BLUE.filled(),
                    10,
                )
            }))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(
                points
                    .iter()
                    .map(|(x, s)| Circle::new((*x, s.mean), 4, BLUE.filled())),
            )
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(cell: &str, success: bool, error: f64) -> JobResult {
        JobResult {
            job: format!("{cell}{error}"),
            cell: [("controller".to_string(), cell.to_string())].into(),
            seed: 1,
            episode: Some(0),
            args: Vec::new(),
            backend: "local".into(),
            wall_s: 1.0,
            sha256: String::new(),
            result: serde_json::json!({
                "success": success, "held_at_end": true,
                "final_payload_error_m": error, "max_swing_deg": 10.0,
                "settle_s": 10.0 * error, "pendulum_max_deg": 4.0, "tail_speed_rms_m_s": 0.05
            }),
        }
    }

    #[test]
    fn cells_get_means_and_spreads() {
        let rs = [
            result("mpc", true, 0.1),
            result("pid", false, 0.5),
            result("mpc", false, 0.3),
        ];
        let refs: Vec<&JobResult> = rs.iter().collect();
        let cells = summarize(&refs);
        assert_eq!(cells.len(), 2);
        assert_eq!(
            (cells[0].cell.as_str(), cells[0].jobs),
            ("controller=mpc", 2)
        );
        assert_eq!(cells[0].success.mean, 0.5);
        let e = cells[0].final_error_m.unwrap();
        assert!((e.mean - 0.2).abs() < 1e-12 && (e.std - 0.02f64.sqrt()).abs() < 1e-12);
        assert_eq!(cells[1].final_error_m.unwrap().std, 0.0);
        let t = table(&cells);
        assert!(
            t.contains(
                "| controller=mpc | 2 | 50 % | 100 % | 2.00 ± 1.41 | 4.0 ± 0.0 | 0.050 ± 0.000 \
                 | 0.200 ± 0.141 | 10.0 ± 0.0 |"
            ),
            "{t}"
        );
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("s.svg");
        plot(&cells, "t", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("controller=pid"),
            "{}",
            &text[..200.min(text.len())]
        );
    }
}
