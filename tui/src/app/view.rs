//! Drawing: a pure function of the [`UiModel`] and the key map, so TestBackend snapshots show exactly what
//! an operator sees. Fits 80x24 and uses more room when there is more.

use super::keymap::{Binding, KeyMap, UiAction};
use super::model::{LogLevel, Tab, UiModel};
use ratatui::layout::{Alignment, Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Borders, Chart, Clear, Dataset, Gauge, GraphType, Paragraph, Row, Table, Tabs, Wrap,
};
use ratatui::Frame;
use softgrasp_engine::devices::{HAND_CUBE_ID, TACTILE_CHANNELS};
use softgrasp_engine::joints::{Joint, RIGHT_ARM};
use softgrasp_engine::Command;

pub const MIN_WIDTH: u16 = 60;
pub const MIN_HEIGHT: u16 = 16;

pub fn draw(f: &mut Frame, m: &UiModel, keys: &KeyMap) {
    let area = f.area();
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let msg = format!(
            "terminal too small: {}x{}\nsoftgrasp needs at least {MIN_WIDTH}x{MIN_HEIGHT}\n\n{} e-stop · q quit",
            area.width,
            area.height,
            estop_key(keys)
        );
        let estop = m.state.as_ref().is_some_and(|s| s.estop);
        let style = if estop {
            Style::default().fg(Color::White).bg(Color::Red)
        } else {
            Style::default()
        };
        f.render_widget(
            Paragraph::new(msg)
                .style(style)
                .alignment(Alignment::Center)
                .wrap(Wrap { trim: true }),
            area,
        );
        return;
    }
    let log_lines = if area.height >= 40 { 8 } else { 3 };
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(2),
            Constraint::Length(1),
            Constraint::Min(6),
            Constraint::Length(log_lines + 2),
            Constraint::Length(1),
            Constraint::Length(1),
        ])
        .split(area);
    header(f, rows[0], m, keys);
    tabs(f, rows[1], m);
    match m.tab {
        Tab::Babble => babble(f, rows[2], m),
        Tab::Train => train(f, rows[2], m),
        Tab::Camera => camera(f, rows[2], m),
        Tab::Tactile => tactile(f, rows[2], m),
        Tab::Task => task(f, rows[2], m),
        Tab::Replay => replay(f, rows[2], m),
    }
    log_pane(f, rows[3], m);
    status(f, rows[4], m);
    footer(f, rows[5], m, keys);
    if m.help {
        help(f, area, keys);
    }
}

fn estop_key(keys: &KeyMap) -> String {
    keys.keys
        .iter()
        .find(|(_, b)| matches!(b, Binding::Engine(Command::Estop { .. })))
        .map(|(k, _)| k.clone())
        .unwrap_or_else(|| "?".into())
}

fn header(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Min(30), Constraint::Length(24)])
        .split(area);
    let (line1, line2) = match &m.state {
        None => (Line::from("softgrasp · connecting to the engine"), Line::from("")),
        Some(s) => {
            let link = format!("{:?}", s.devices.arm_link).to_lowercase();
            let stiff = s
                .arm
                .map(|a| format!("{:.2}", a.stiffness))
                .unwrap_or_else(|| "?".into());
            let pump = s
                .gripper
                .map(|g| {
                    format!(
                        "{} {:.0}%",
                        format!("{:?}", g.pump).to_lowercase(),
                        g.inflation * 100.0
                    )
                })
                .unwrap_or_else(|| "?".into());
            let job = match &s.job {
                Some(j) if j.paused => format!("{} (paused)", j.name),
                Some(j) => j.name.clone(),
                None => "idle".into(),
            };
            let rec = s
                .recording
                .clone()
                .map(|r| format!("● REC {r}"))
                .unwrap_or_else(|| "not recording".into());
            (
                Line::from(vec![
                    Span::styled("softgrasp ", Style::default().add_modifier(Modifier::BOLD)),
                    Span::raw(format!(
                        "arm {} [{link}] stiffness {stiff} · job {job}",
                        s.devices.arm
                    )),
                ]),
                Line::from(format!(
                    "camera {} · tactile {} · pump {} {pump} · {rec}",
                    s.devices.camera, s.devices.tactile, s.devices.gripper
                )),
            )
        }
    };
    f.render_widget(Paragraph::new(vec![line1, line2]), cols[0]);
    let latched = m.state.as_ref().is_some_and(|s| s.estop);
    let (text, style) = if latched {
        (
            vec![
                Line::from(" ■ E-STOP LATCHED "),
                Line::from(format!(" {} resets ", reset_key(keys))),
            ],
            Style::default()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        (
            vec![
                Line::from(" e-stop ready "),
                Line::from(format!(" [{}] to stop ", estop_key(keys))),
            ],
            Style::default().fg(Color::Black).bg(Color::Green),
        )
    };
    f.render_widget(
        Paragraph::new(text).style(style).alignment(Alignment::Center),
        cols[1],
    );
}

fn reset_key(keys: &KeyMap) -> String {
    keys.key_for(&Binding::Engine(Command::Reset))
        .unwrap_or("reset")
        .to_string()
}

fn tabs(f: &mut Frame, area: Rect, m: &UiModel) {
    let titles: Vec<Line> = Tab::ALL
        .iter()
        .enumerate()
        .map(|(i, t)| Line::from(format!("{} {}", i + 1, t.title())))
        .collect();
    f.render_widget(
        Tabs::new(titles)
            .select(m.tab.index())
            .highlight_style(Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED)),
        area,
    );
}

fn block(title: &str) -> Block<'_> {
    Block::default().borders(Borders::ALL).title(title)
}

fn joints_table(m: &UiModel) -> Table<'static> {
    let arm = m.state.as_ref().and_then(|s| s.arm);
    let rows: Vec<Row> = RIGHT_ARM
        .iter()
        .map(|spec| {
            let (meas, cmd) = arm
                .map(|a| (a.measured[spec.joint], a.commanded[spec.joint]))
                .unwrap_or((f64::NAN, f64::NAN));
            let frac = ((meas - spec.min) / (spec.max - spec.min)).clamp(0.0, 1.0);
            let width = 12usize;
            let pos = if meas.is_finite() {
                (frac * (width - 1) as f64).round() as usize
            } else {
                width
            };
            let bar: String = (0..width).map(|i| if i == pos { '┃' } else { '─' }).collect();
            Row::new(vec![
                spec.joint.name().to_string(),
                fmt_deg(meas),
                fmt_deg(cmd),
                format!("{:.0}..{:.0}", spec.min.to_degrees(), spec.max.to_degrees()),
                bar,
            ])
        })
        .collect();
    Table::new(
        rows,
        [
            Constraint::Length(15),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(10),
            Constraint::Min(8),
        ],
    )
    .header(
        Row::new(vec!["joint", "meas°", "cmd°", "limits°", "position"])
            .style(Style::default().add_modifier(Modifier::BOLD)),
    )
}

fn fmt_deg(rad: f64) -> String {
    if rad.is_finite() {
        format!("{:7.1}", rad.to_degrees())
    } else {
        "     ?".into()
    }
}

fn babble(f: &mut Frame, area: Rect, m: &UiModel) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(45), Constraint::Percentage(55)])
        .split(area);
    let left = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Length(3), Constraint::Min(3)])
        .split(cols[0]);
    let job = m.state.as_ref().and_then(|s| s.job.as_ref());
    let (ratio, label) = match job {
        Some(j) if j.total > 0 => (
            (j.done as f64 / j.total as f64).clamp(0.0, 1.0),
            format!(
                "{} {}/{}{}",
                j.name,
                j.done,
                j.total,
                if j.paused { " paused" } else { "" }
            ),
        ),
        Some(j) => (0.0, format!("{} running", j.name)),
        None => (0.0, "no job: m babbles modulation, i babbles IK".into()),
    };
    f.render_widget(
        Gauge::default()
            .block(block("progress"))
            .ratio(ratio)
            .label(label),
        left[0],
    );
    let learned = m
        .state
        .as_ref()
        .and_then(|s| serde_json::to_value(&s.learned).ok())
        .map(|v| summary_lines(&v))
        .unwrap_or_default();
    let text = if learned.is_empty() {
        vec![Line::from("nothing learned yet")]
    } else {
        learned
    };
    f.render_widget(
        Paragraph::new(text)
            .block(block("data and models"))
            .wrap(Wrap { trim: true }),
        left[1],
    );
    f.render_widget(joints_table(m).block(block("joints")), cols[1]);
}

/// Flatten a small JSON object into `key: value` lines (numbers rounded).
fn summary_lines(v: &serde_json::Value) -> Vec<Line<'static>> {
    let mut out = Vec::new();
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut Vec<Line<'static>>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, x, out);
                }
            }
            serde_json::Value::Array(a) if a.len() > 6 => {
                out.push(Line::from(format!("{prefix}: [{} values]", a.len())))
            }
            serde_json::Value::Number(n) => {
                let s = match n.as_f64() {
                    Some(x) if x.fract() != 0.0 => format!("{x:.5}"),
                    _ => n.to_string(),
                };
                out.push(Line::from(format!("{prefix}: {s}")))
            }
            serde_json::Value::Null => {}
            other => out.push(Line::from(format!("{prefix}: {other}"))),
        }
    }
    walk("", v, &mut out);
    out
}

fn train(f: &mut Frame, area: Rect, m: &UiModel) {
    if m.loss.is_empty() {
        f.render_widget(
            Paragraph::new(
                "no training yet: M trains the modulation networks, I the inverse model (after babbling)",
            )
            .block(block("loss (RMSE per epoch)"))
            .wrap(Wrap { trim: true }),
            area,
        );
        return;
    }
    let n = m.loss.len() as u32;
    let cells = Layout::default()
        .direction(Direction::Horizontal)
        .constraints((0..n).map(|_| Constraint::Ratio(1, n)).collect::<Vec<_>>())
        .split(area);
    for ((net, curve), cell) in m.loss.iter().zip(cells.iter()) {
        // log10 of RMSE: losses span decades during training.
        let train: Vec<(f64, f64)> = curve
            .iter()
            .map(|e| (e.epoch as f64, e.train.max(1e-12).log10()))
            .collect();
        let test: Vec<(f64, f64)> = curve
            .iter()
            .map(|e| (e.epoch as f64, e.test.max(1e-12).log10()))
            .collect();
        let xmax = curve.last().map(|e| e.epoch as f64).unwrap_or(1.0).max(1.0);
        let (lo, hi) = train
            .iter()
            .chain(test.iter())
            .fold((f64::MAX, f64::MIN), |(lo, hi), (_, y)| (lo.min(*y), hi.max(*y)));
        let (lo, hi) = (lo.floor(), hi.ceil().max(lo.floor() + 1.0));
        let last = curve.last().copied();
        let title = match last {
            Some(e) => format!("{net}: epoch {} train {:.5} test {:.5}", e.epoch, e.train, e.test),
            None => net.clone(),
        };
        let chart = Chart::new(vec![
            Dataset::default()
                .name("train")
                .marker(symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(Color::Cyan))
                .data(&train),
            Dataset::default()
                .name("test")
                .marker(symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(Color::Yellow))
                .data(&test),
        ])
        .block(block(&title))
        .x_axis(
            Axis::default()
                .bounds([0.0, xmax])
                .labels(vec![Line::from("0"), Line::from(format!("{xmax:.0}"))]),
        )
        .y_axis(Axis::default().bounds([lo, hi]).labels(vec![
            Line::from(format!("1e{lo:.0}")),
            Line::from(format!("1e{hi:.0}")),
        ]));
        f.render_widget(chart, *cell);
    }
}

fn camera(f: &mut Frame, area: Rect, m: &UiModel) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
        .split(area);
    let cubes = m.cubes();
    let target = m.highlighted_target();
    let selected = m.state.as_ref().and_then(|s| s.selected_target);
    // Schematic camera view: each cube at its pinhole projection (normalised image coordinates).
    let view = ratatui::widgets::canvas::Canvas::default()
        .block(block("camera view"))
        .x_bounds([-0.6, 0.6])
        .y_bounds([-0.45, 0.45])
        .paint(|ctx| {
            for c in &cubes {
                let [x, y, z] = c.pose.position;
                if z <= 0.0 {
                    continue;
                }
                let (u, v) = (x / z, -y / z);
                let color = if Some(c.id) == selected {
                    Color::Green
                } else if Some(c.id) == target {
                    Color::Yellow
                } else if c.id == HAND_CUBE_ID {
                    Color::Cyan
                } else {
                    Color::White
                };
                let half = 0.02 / z;
                ctx.draw(&ratatui::widgets::canvas::Rectangle {
                    x: u - half,
                    y: v - half,
                    width: 2.0 * half,
                    height: 2.0 * half,
                    color,
                });
                ctx.print(
                    u + half,
                    v + half,
                    Span::styled(c.id.to_string(), Style::default().fg(color)),
                );
            }
        });
    f.render_widget(view, cols[0]);
    let rows: Vec<Row> = cubes
        .iter()
        .map(|c| {
            let mark = if Some(c.id) == selected {
                "★"
            } else if Some(c.id) == target {
                "▶"
            } else {
                " "
            };
            let name = if c.id == HAND_CUBE_ID {
                format!("{} hand", c.id)
            } else {
                format!("{} target", c.id)
            };
            let p = c.pose.position;
            let r = c.pose.rotvec;
            Row::new(vec![
                mark.to_string(),
                name,
                format!("{:.1},{:.1},{:.1}", p[0] * 100.0, p[1] * 100.0, p[2] * 100.0),
                format!(
                    "{:.0},{:.0},{:.0}",
                    r[0].to_degrees(),
                    r[1].to_degrees(),
                    r[2].to_degrees()
                ),
            ])
        })
        .collect();
    let age = m
        .state
        .as_ref()
        .and_then(|s| s.cubes.as_ref().map(|(t, _)| s.time - t));
    let title = match age {
        Some(a) => format!("cubes (age {:.0} ms) ↑↓ enter picks", a * 1000.0),
        None => "cubes: no camera data yet".into(),
    };
    let table = Table::new(
        rows,
        [
            Constraint::Length(1),
            Constraint::Length(9),
            Constraint::Length(17),
            Constraint::Min(10),
        ],
    )
    .header(
        Row::new(vec!["", "cube", "position cm", "rotvec °"])
            .style(Style::default().add_modifier(Modifier::BOLD)),
    )
    .block(block(&title));
    f.render_widget(table, cols[1]);
}

/// MPR121 touch threshold, counts below baseline (the board's usual 12).
const TOUCH_THRESHOLD: f64 = 12.0;
/// Counts below baseline drawn as a full bar.
const BAR_FULL_SCALE: f64 = 120.0;

fn tactile(f: &mut Frame, area: Rect, m: &UiModel) {
    let frame = m.state.as_ref().and_then(|s| s.tactile.clone());
    let Some(frame) = frame else {
        f.render_widget(
            Paragraph::new("no tactile data yet").block(block("tactile")),
            area,
        );
        return;
    };
    let mut lines = Vec::new();
    if frame.filtered.len() != TACTILE_CHANNELS {
        lines.push(Line::styled(
            format!(
                "frame has {} channels, expected {TACTILE_CHANNELS}: not shown",
                frame.filtered.len()
            ),
            Style::default().fg(Color::Red),
        ));
    } else {
        let width = (area.width as usize).saturating_sub(34).clamp(8, 60);
        let thr = ((TOUCH_THRESHOLD / BAR_FULL_SCALE) * width as f64).round() as usize;
        for finger in 0..4 {
            lines.push(Line::styled(
                format!("finger {}", finger + 1),
                Style::default().add_modifier(Modifier::BOLD),
            ));
            for s in 0..3 {
                let ch = finger * 3 + s;
                let filtered = frame.filtered[ch];
                let base = frame
                    .baseline
                    .as_ref()
                    .and_then(|b| b.get(ch).copied())
                    .unwrap_or(filtered);
                let delta = base - filtered;
                let n = ((delta.max(0.0) / BAR_FULL_SCALE).min(1.0) * width as f64).round() as usize;
                let bar: String = (0..width)
                    .map(|i| {
                        if i < n {
                            '█'
                        } else if i == thr {
                            '│'
                        } else {
                            '·'
                        }
                    })
                    .collect();
                let touched = delta >= TOUCH_THRESHOLD;
                lines.push(Line::from(vec![
                    Span::raw(format!(" ch{ch:02} ")),
                    Span::styled(
                        bar,
                        Style::default().fg(if touched { Color::Yellow } else { Color::DarkGray }),
                    ),
                    Span::raw(format!(" {filtered:4.0}/{base:4.0} Δ{delta:4.0}")),
                ]));
            }
        }
    }
    let title = format!(
        "tactile seq {} · bars: counts below baseline, │ threshold {TOUCH_THRESHOLD:.0}",
        frame.seq
    );
    f.render_widget(Paragraph::new(lines).block(block(&title)), area);
}

fn task(f: &mut Frame, area: Rect, m: &UiModel) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(40), Constraint::Percentage(60)])
        .split(area);
    let job = m.state.as_ref().and_then(|s| s.job.as_ref());
    let mut lines = match job {
        Some(j) => {
            let mut l = vec![Line::from(format!(
                "{}{}",
                j.name,
                if j.paused { " (paused)" } else { "" }
            ))];
            l.extend(summary_lines(&j.detail));
            l
        }
        None => vec![Line::from(
            "no task: g grasps straight through, G one step at a time",
        )],
    };
    if let Some(last) = m.state.as_ref().map(|s| &s.last).filter(|v| !v.is_null()) {
        lines.push(Line::from(""));
        lines.push(Line::styled(
            "last result",
            Style::default().add_modifier(Modifier::BOLD),
        ));
        lines.extend(summary_lines(last));
    }
    f.render_widget(
        Paragraph::new(lines)
            .block(block("task"))
            .wrap(Wrap { trim: true }),
        cols[0],
    );
    let t_end = m.joints.back().map(|(t, _)| *t).unwrap_or(0.0);
    let colors = [
        Color::Cyan,
        Color::Yellow,
        Color::Green,
        Color::Magenta,
        Color::Blue,
    ];
    let series: Vec<Vec<(f64, f64)>> = Joint::ALL
        .iter()
        .map(|j| {
            m.joints
                .iter()
                .map(|(t, a)| (t - t_end, a[j.index()].to_degrees()))
                .collect()
        })
        .collect();
    let datasets: Vec<Dataset> = Joint::ALL
        .iter()
        .zip(series.iter())
        .zip(colors)
        .map(|((j, s), c)| {
            Dataset::default()
                .name(&j.name()[1..])
                .marker(symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(c))
                .data(s)
        })
        .collect();
    let chart = Chart::new(datasets)
        .block(block("joint angles, last 20 s (°)"))
        .x_axis(
            Axis::default()
                .bounds([-20.0, 0.0])
                .labels(vec![Line::from("-20 s"), Line::from("now")]),
        )
        .y_axis(Axis::default().bounds([-120.0, 120.0]).labels(vec![
            Line::from("-120"),
            Line::from("0"),
            Line::from("120"),
        ]));
    f.render_widget(chart, cols[1]);
}

fn replay(f: &mut Frame, area: Rect, _m: &UiModel) {
    f.render_widget(
        Paragraph::new(
            "live session: no recording is being replayed. Start `softgrasp replay SESSION` to review one.",
        )
        .block(block("replay"))
        .wrap(Wrap { trim: true }),
        area,
    );
}

fn log_pane(f: &mut Frame, area: Rect, m: &UiModel) {
    let n = area.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = m
        .log
        .iter()
        .rev()
        .take(n)
        .rev()
        .map(|l| {
            let style = match l.level {
                LogLevel::Info => Style::default(),
                LogLevel::Warn => Style::default().fg(Color::Yellow),
                LogLevel::Error => Style::default().fg(Color::Red),
            };
            Line::styled(format!("{:8.2} {}", l.time, l.text), style)
        })
        .collect();
    f.render_widget(Paragraph::new(lines).block(block("log")), area);
}

fn status(f: &mut Frame, area: Rect, m: &UiModel) {
    let text = if m.engine_alive {
        m.status.clone()
    } else {
        "ENGINE STOPPED: see the log file; q quits".into()
    };
    f.render_widget(
        Paragraph::new(text).style(Style::default().add_modifier(Modifier::REVERSED)),
        area,
    );
}

/// The few keys that matter on each screen, then the ones that matter everywhere.
fn footer(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
    let here: &[&str] = match m.tab {
        Tab::Babble => &["babble modulation", "babble ik", "pause", "resume", "cancel"],
        Tab::Train => &["train modulation", "train ik"],
        Tab::Camera => &["ui:pick-target"],
        Tab::Tactile => &[],
        Tab::Task => &["grasp", "grasp step", "step", "run", "abort", "release"],
        Tab::Replay => &[],
    };
    let mut spans = Vec::new();
    for b in here.iter().chain(["ui:help", "ui:quit"].iter()) {
        let Ok(binding) = Binding::parse(b) else { continue };
        if let Some(k) = keys.key_for(&binding) {
            let label = match &binding {
                Binding::Ui(UiAction::PickTarget) => "pick".to_string(),
                other => other.describe(),
            };
            spans.push(Span::styled(
                format!(" {k} "),
                Style::default().add_modifier(Modifier::REVERSED),
            ));
            spans.push(Span::raw(format!(" {label}  ")));
        }
    }
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn help(f: &mut Frame, area: Rect, keys: &KeyMap) {
    let w = area.width.min(70);
    let h = area.height.min(keys.keys.len() as u16 + 2);
    let r = Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    };
    let rows: Vec<Row> = keys
        .keys
        .iter()
        .map(|(k, b)| Row::new(vec![k.clone(), b.describe()]))
        .collect();
    f.render_widget(Clear, r);
    f.render_widget(
        Table::new(rows, [Constraint::Length(10), Constraint::Min(20)]).block(block("keys (? closes)")),
        r,
    );
}
