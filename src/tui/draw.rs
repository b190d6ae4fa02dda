//! Drawing the dashboard: top (x–y) and side (x–z) views, charts, status and key help. Pure: it
//! reads a [`Dashboard`] and writes a frame, so it is tested with ratatui's `TestBackend`.

use super::dashboard::Dashboard;
use rapier3d::glamx::Vec3;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style, Stylize};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Circle, Line as CanvasLine, Points, Rectangle};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph, Wrap};
use ratatui::Frame;

/// The smallest terminal the dashboard draws in.
pub const MIN_WIDTH: u16 = 80;
/// The smallest terminal the dashboard draws in.
pub const MIN_HEIGHT: u16 = 24;

/// Lines of the status block under the charts.
const STATUS_LINES: u16 = 7;

/// Key help of the live dashboard (fits 80 columns).
pub const LIVE_KEYS: &str =
    "wasd←→↑↓ fly·␣ hover·g wpt·tcm mode·l learn·p pause·. step·+- speed·n new·q quit";
/// Key help of the replay dashboard.
pub const REPLAY_KEYS: &str =
    "space/p pause · . step · +/- speed · ←/→ seek 5 s · home/end · q quit";

/// Draws the whole dashboard (or a "too small" notice).
pub fn draw(frame: &mut Frame, d: &Dashboard, keys: &str) {
    let area = frame.area();
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let text = vec![
            Line::from("skyhaul".bold()),
            Line::from(format!(
                "terminal too small: {}×{}",
                area.width, area.height
            )),
            Line::from(format!(
                "needs at least {MIN_WIDTH}×{MIN_HEIGHT}: enlarge it, or press q to quit"
            )),
        ];
        let y = area.height.saturating_sub(3) / 2;
        let centred = Rect {
            x: area.x,
            y: area.y + y,
            width: area.width,
            height: area.height.min(3),
        };
        frame.render_widget(
            Paragraph::new(text)
                .alignment(Alignment::Center)
                .wrap(Wrap { trim: true }),
            centred,
        );
        return;
    }
    let chart_height = match area.height {
        34.. => 10,
        28.. => 7,
        _ => 6,
    };
    let [title, views, charts, status, help] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(8),
        Constraint::Length(chart_height),
        Constraint::Length(STATUS_LINES),
        Constraint::Length(1),
    ])
    .areas(area);
    draw_title(frame, title, d);
    let [top, side] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(views);
    draw_view(frame, top, d, View::Top);
    draw_view(frame, side, d, View::Side);
    draw_charts(frame, charts, d);
    draw_status(frame, status, d);
    frame.render_widget(
        Paragraph::new(keys).style(Style::default().fg(Color::DarkGray)),
        help,
    );
}

fn mode_color(mode: &str) -> Color {
    match mode {
        "TELEOP" => Color::Yellow,
        "PID" => Color::Cyan,
        "MPC" => Color::Magenta,
        _ => Color::Green,
    }
}

fn draw_title(frame: &mut Frame, area: Rect, d: &Dashboard) {
    let mut spans = vec![
        Span::styled(" skyhaul ", Style::default().add_modifier(Modifier::BOLD)),
        Span::styled(
            format!(" {} ", d.mode),
            Style::default().fg(Color::Black).bg(mode_color(&d.mode)),
        ),
        Span::raw(format!(
            " {} · episode {} · seed {} · t {:.1} s ",
            d.scenario, d.episode, d.seed, d.sim_time_s
        )),
    ];
    if d.paused {
        spans.push(Span::styled(
            " PAUSED ",
            Style::default().fg(Color::Black).bg(Color::White),
        ));
    }
    if let Some((i, n)) = d.replay_position {
        spans.push(Span::raw(format!(" step {i}/{n} ")));
    }
    frame.render_widget(Paragraph::new(Line::from(spans)), area);
}

#[derive(Clone, Copy, PartialEq)]
enum View {
    Top,
    Side,
}

/// The window a view shows: around the team and the goal, at least 8 m wide.
fn window(d: &Dashboard, pick: impl Fn(Vec3) -> (f64, f64)) -> ([f64; 2], [f64; 2]) {
    let mut points: Vec<(f64, f64)> = d.state.drones.iter().map(|x| pick(x.position_m)).collect();
    if let Some(p) = &d.state.payload {
        points.push(pick(p.position_m));
    }
    points.push(pick(d.goal_m));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
    {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if x0 > x1 {
        return ([-5.0, 5.0], [-5.0, 5.0]);
    }
    let span = ((x1 - x0).max(y1 - y0) * 1.3).max(8.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (
        [cx - span / 2.0, cx + span / 2.0],
        [cy - span / 2.0, cy + span / 2.0],
    )
}

fn draw_view(frame: &mut Frame, area: Rect, d: &Dashboard, view: View) {
    let pick = move |v: Vec3| -> (f64, f64) {
        match view {
            View::Top => (v.x as f64, v.y as f64),
            View::Side => (v.x as f64, v.z as f64),
        }
    };
    let (xb, mut yb) = window(d, pick);
    if view == View::Side {
        // The ground stays in view.
        let h = yb[1] - yb[0];
        let bottom = yb[0].clamp(-1.0, -0.5);
        yb = [bottom, bottom + h];
    }
    let title = match view {
        View::Top => format!(" top x–y ({:.0} m) ", xb[1] - xb[0]),
        View::Side => format!(" side x–z ({:.0} m) ", xb[1] - xb[0]),
    };
    let trail: Vec<(f64, f64)> = d.trail.iter().map(|p| pick(*p)).collect();
    let canvas = Canvas::default()
        .block(Block::bordered().title(title))
        .marker(Marker::Braille)
        .x_bounds(xb)
        .y_bounds(yb)
        .paint(|ctx| {
            if view == View::Side {
                ctx.draw(&CanvasLine {
                    x1: xb[0],
                    y1: 0.0,
                    x2: xb[1],
                    y2: 0.0,
                    color: Color::DarkGray,
                });
            }
            ctx.draw(&Points {
                coords: &trail,
                color: Color::DarkGray,
            });
            let (gx, gy) = pick(d.goal_m);
            ctx.draw(&Circle {
                x: gx,
                y: gy,
                radius: 0.5,
                color: Color::Green,
            });
            for (i, (a, b)) in d.cables.iter().enumerate() {
                let (x1, y1) = pick(*a);
                let (x2, y2) = pick(*b);
                let taut = d.cables_taut.get(i).copied().unwrap_or(true);
                ctx.draw(&CanvasLine {
                    x1,
                    y1,
                    x2,
                    y2,
                    color: if taut { Color::White } else { Color::DarkGray },
                });
            }
            if let Some(p) = &d.state.payload {
                let (px, py) = pick(p.position_m);
                ctx.draw(&Rectangle {
                    x: px - 0.2,
                    y: py - 0.15,
                    width: 0.4,
                    height: 0.3,
                    color: Color::LightRed,
                });
            }
            ctx.layer();
            for (i, drone) in d.state.drones.iter().enumerate() {
                let (x, y) = pick(drone.position_m);
                let failed = d.failed.get(i).copied().unwrap_or(false);
                let color = if failed {
                    Color::Red
                } else if i == d.leader {
                    Color::Yellow
                } else {
                    Color::Cyan
                };
                ctx.draw(&Circle {
                    x,
                    y,
                    radius: 0.25,
                    color,
                });
                let label = if failed {
                    format!("{i}✗")
                } else {
                    format!("{i}")
                };
                ctx.print(
                    x + 0.3,
                    y + 0.3,
                    Span::styled(label, Style::default().fg(color)),
                );
            }
            ctx.print(
                gx + 0.4,
                gy,
                Span::styled("goal", Style::default().fg(Color::Green)),
            );
        });
    frame.render_widget(canvas, area);
}

fn draw_charts(frame: &mut Frame, area: Rect, d: &Dashboard) {
    let [a, b, c] = Layout::horizontal([
        Constraint::Ratio(1, 3),
        Constraint::Ratio(1, 3),
        Constraint::Ratio(1, 3),
    ])
    .areas(area);
    let t1 = d.history.back().map(|s| s.time_s).unwrap_or(0.0).max(1.0);
    let t0 = (t1 - super::dashboard::HISTORY_S).max(0.0);
    let series = |f: fn(&super::dashboard::Sample) -> f64| -> Vec<(f64, f64)> {
        d.history
            .iter()
            .map(|s| (s.time_s, f(s)))
            .filter(|(_, v)| v.is_finite())
            .collect()
    };
    let formation = series(|s| s.formation_error_m);
    let pendulum = series(|s| s.pendulum_deg);
    let reward = series(|s| s.reward);
    chart(
        frame,
        a,
        "formation error m",
        &formation,
        [t0, t1],
        Color::Cyan,
        false,
    );
    chart(
        frame,
        b,
        "pendulum °",
        &pendulum,
        [t0, t1],
        Color::Yellow,
        false,
    );
    chart(frame, c, "reward", &reward, [t0, t1], Color::Magenta, true);
}

fn chart(
    frame: &mut Frame,
    area: Rect,
    title: &str,
    data: &[(f64, f64)],
    xb: [f64; 2],
    color: Color,
    negative: bool,
) {
    let (lo, hi) = data.iter().fold((f64::MAX, f64::MIN), |(lo, hi), (_, v)| {
        (lo.min(*v), hi.max(*v))
    });
    let (lo, hi) = if data.is_empty() {
        (0.0, 1.0)
    } else if negative {
        (lo.min(0.0), hi.max(lo + 1e-3).max(0.0))
    } else {
        (0.0, (hi * 1.2).max(1e-3))
    };
    let last = data
        .last()
        .map(|(_, v)| format!(" {v:.3} "))
        .unwrap_or_default();
    let dataset = Dataset::default()
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(color))
        .data(data);
    let widget = Chart::new(vec![dataset])
        .block(
            Block::bordered()
                .title(format!(" {title} "))
                .title_bottom(Line::from(last).right_aligned()),
        )
        .x_axis(Axis::default().bounds(xb))
        .y_axis(
            Axis::default()
                .bounds([lo, hi])
                .labels([format!("{lo:.2}"), format!("{hi:.2}")]),
        );
    frame.render_widget(widget, area);
}

fn draw_status(frame: &mut Frame, area: Rect, d: &Dashboard) {
    let (goal_err, pendulum, formation) = match &d.metrics {
        Some(m) => (
            format!("{:.2} m", m.goal_error_m),
            format!("{:.1}° (max {:.1}°)", m.pendulum_deg, d.pendulum_max_deg),
            format!("{:.2} m", m.mean_follower_error_m(d.leader)),
        ),
        None => ("–".into(), "–".into(), "–".into()),
    };
    let pendulum = if d.state.payload.is_some() {
        format!(" · pendulum {pendulum}")
    } else {
        String::new()
    };
    let settled = match d.settled_since_s {
        Some(t) => format!("settled at {t:.1} s"),
        None => "settling".into(),
    };
    let lead = d
        .state
        .drones
        .get(d.leader)
        .map(|l| {
            format!(
                "leader ({:+.1}, {:+.1}, {:+.1}) m",
                l.position_m.x, l.position_m.y, l.position_m.z
            )
        })
        .unwrap_or_default();
    let [ax_r, ax_p, ax_y, ax_c] = d.teleop_axes;
    let grey = Style::default().fg(Color::DarkGray);
    let recording = std::path::Path::new(&d.recording)
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_else(|| d.recording.clone());
    // A replay shows one recording's episodes, not a session's modes side by side.
    let settles = if d.mode == "REPLAY" {
        String::new()
    } else {
        d.settles.line(d.mpc_label.as_deref())
    };
    let lines = vec![
        Line::from(vec![
            Span::styled("mode ", grey),
            Span::styled(d.mode.clone(), Style::default().fg(mode_color(&d.mode)).bold()),
            Span::raw(format!(
                "  rt {:.2}× ({})  plan {:.2} ms  sticks r{ax_r:+.2} p{ax_p:+.2} y{ax_y:+.2} c{ax_c:+.2}",
                d.realtime_factor, d.speed, d.planning_ms
            )),
        ]),
        Line::from(format!(
            "goal {goal_err} · {settled}{pendulum} · formation {formation}"
        )),
        Line::from(Span::styled(settles, Style::default().fg(Color::LightCyan))),
        Line::from(vec![
            Span::raw(format!("{lead}  return {:.1}", d.return_)),
            Span::styled("  rec ", grey),
            Span::raw(recording),
        ]),
        Line::from(vec![Span::styled("learning ", grey), Span::raw(d.learning.clone())]),
        Line::from(vec![Span::styled("zenoh ", grey), Span::raw(d.zenoh.clone())]),
        Line::from(if d.faults.is_empty() {
            Span::styled(d.message.clone(), Style::default().fg(Color::LightYellow))
        } else {
            // A failure outranks the last message.
            Span::styled(d.faults.clone(), Style::default().fg(Color::LightRed))
        }),
    ];
    frame.render_widget(Paragraph::new(lines).block(Block::default()), area);
}
