//! Drawing: a pure function of the [`UiModel`] and the key map, so TestBackend snapshots show exactly what
//! an operator sees. Fits 80x24 and uses more room when there is more.

use super::keymap::{Binding, KeyMap, UiAction};
use super::model::{LogLevel, Tab, UiModel};
use super::replay::{ReplayControl, ReplayStatus};
use ratatui::layout::{Alignment, Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Bar, BarChart, BarGroup, Block, Borders, Chart, Clear, Dataset, Gauge, GraphType, Paragraph, Row,
    Table, Tabs, Wrap,
};
use ratatui::Frame;
use softgrasp_engine::devices::{HAND_CUBE_ID, TACTILE_CHANNELS};
use softgrasp_engine::joints::{Joint, LEARNED_JOINTS, RIGHT_ARM};
use softgrasp_engine::session::replay::ReplayMode;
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
    let rows = main_rows(area);
    header(f, rows[0], m, keys);
    tabs(f, rows[1], m);
    match m.tab {
        Tab::Babble => babble(f, rows[2], m, keys),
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

/// The e-stop key to show: the plainest one bound (`space` rather than `ctrl-space`).
/// Header, tabs, screen body, log, status, footer: shared with the mouse handler so clicks land where
/// things are drawn.
pub fn main_rows(area: Rect) -> std::rc::Rc<[Rect]> {
    let log_lines = if area.height >= 40 { 8 } else { 3 };
    Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(2),
            Constraint::Length(1),
            Constraint::Min(6),
            Constraint::Length(log_lines + 2),
            Constraint::Length(1),
            Constraint::Length(1),
        ])
        .split(area)
}

/// The camera screen's view (left) and cube table (right).
pub fn camera_columns(body: Rect) -> std::rc::Rc<[Rect]> {
    Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
        .split(body)
}

fn estop_key(keys: &KeyMap) -> String {
    keys.keys
        .iter()
        .filter(|(_, b)| matches!(b, Binding::Engine(Command::Estop { .. })))
        .min_by_key(|(k, _)| k.len())
        .map(|(k, _)| k.clone())
        .unwrap_or_else(|| "?".into())
}

/// The camera in the header: what it is, and for a live one its frame rate, the age of the frame in use
/// and the frames it dropped; in red when no camera watches the arm or its link is down.
fn camera_spans(d: &softgrasp_engine::engine::DeviceSummary) -> Vec<Span<'static>> {
    let alarm = Style::default()
        .fg(Color::White)
        .bg(Color::Red)
        .add_modifier(Modifier::BOLD);
    if !d.camera_watches_arm {
        return vec![Span::styled(
            " NO CAMERA sees the arm: --camera SOURCE ".to_string(),
            alarm,
        )];
    }
    let st = &d.camera_status;
    let mut out = vec![Span::raw(format!("camera {}", d.camera))];
    if st.link != softgrasp_engine::devices::LinkState::Connected {
        let why = st.error.clone().unwrap_or_else(|| "link down".into());
        out.push(Span::styled(
            format!(" {} ({why}) ", format!("{:?}", st.link).to_uppercase()),
            alarm,
        ));
    } else if st.live {
        let fps = st.fps.map_or("? fps".to_string(), |f| format!("{f:.1} fps"));
        let age = st
            .age_in_use
            .map_or(String::new(), |a| format!(" · age {:.0} ms", a * 1e3));
        out.push(Span::raw(format!(" [{fps}{age} · {} dropped]", st.dropped)));
    }
    out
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
            // A held jog key moves the arm: say so where the e-stop is, in a colour that stands out.
            let jogging = s
                .job
                .as_ref()
                .filter(|j| j.name == "jog")
                .map(|j| Span::styled(format!(" JOG {} ", jog_what(j)), jog_style()));
            let rec = s
                .recording
                .clone()
                .map(|r| format!("● REC {r}"))
                .unwrap_or_else(|| "not recording".into());
            if let Some(r) = &m.replay {
                // A replay has no live devices: say whose recording this is and where it stands.
                let what = match r.mode {
                    ReplayMode::Watch => "watch only: nothing moves",
                    ReplayMode::Rerun => "rerun: recorded commands drive the engine",
                };
                (
                    Line::from(vec![
                        Span::styled(
                            format!("REPLAY {} ", r.session),
                            Style::default()
                                .fg(Color::Black)
                                .bg(Color::Cyan)
                                .add_modifier(Modifier::BOLD),
                        ),
                        Span::raw(format!(" stiffness {stiff} · job {job} · pump {pump}")),
                    ]),
                    Line::from(format!(
                        "{} {:.2}/{:.2} s {} · {what}",
                        play_state(r),
                        r.time,
                        r.end,
                        fmt_speed(r.speed)
                    )),
                )
            } else {
                let mut first = vec![
                    Span::styled("softgrasp ", Style::default().add_modifier(Modifier::BOLD)),
                    Span::raw(format!(
                        "arm {} [{link}] stiffness {stiff} · job {job}",
                        s.devices.arm
                    )),
                ];
                if let Some(jog) = jogging {
                    // Before the rest: a narrow terminal cuts the line's end, never this.
                    first.insert(0, jog);
                }
                let mut second = camera_spans(&s.devices);
                second.push(Span::raw(format!(
                    " · tactile {} · pump {} {pump} · {rec}",
                    s.devices.tactile, s.devices.gripper
                )));
                (Line::from(first), Line::from(second))
            }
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
    let jog_joint = super::jog::jog_joint(m);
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
            // The jog keys' joint is marked; its row is bold.
            let (mark, style) = if spec.joint == jog_joint {
                ("▶", Style::default().add_modifier(Modifier::BOLD))
            } else {
                (" ", Style::default())
            };
            Row::new(vec![
                format!("{mark}{}", spec.joint.name()),
                fmt_deg(meas),
                fmt_deg(cmd),
                format!("{:.0}..{:.0}", spec.min.to_degrees(), spec.max.to_degrees()),
                bar,
            ])
            .style(style)
        })
        .collect();
    Table::new(
        rows,
        [
            Constraint::Length(16),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(10),
            Constraint::Min(8),
        ],
    )
    .header(
        Row::new(vec![" joint", "meas°", "cmd°", "limits°", "position"])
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

fn babble(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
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
                "{} {}/{}{}{}",
                j.name,
                j.done,
                j.total,
                if j.paused { " paused" } else { "" },
                m.job_seconds_left()
                    .filter(|_| !j.paused)
                    .map(|s| format!(" · ~{s:.0} s left"))
                    .unwrap_or_default()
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
    let mut text = Vec::new();
    // The running job's own counters (samples kept, refused moves, cubes not seen ...).
    if let Some(j) = job.filter(|j| !j.detail.is_none()) {
        text.push(Line::styled(
            j.name.clone(),
            Style::default().add_modifier(Modifier::BOLD),
        ));
        text.extend(summary_lines(
            &serde_json::to_value(&j.detail).unwrap_or_default(),
        ));
        text.push(Line::from(""));
    }
    if learned.is_empty() {
        text.push(Line::from("nothing learned yet"));
    } else {
        text.extend(learned);
    }
    f.render_widget(
        Paragraph::new(text)
            .block(block("data and models"))
            .wrap(Wrap { trim: true }),
        left[1],
    );
    let b = block("joints");
    let inner = b.inner(cols[1]);
    f.render_widget(b, cols[1]);
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Min(6), Constraint::Length(3)])
        .split(inner);
    f.render_widget(joints_table(m), parts[0]);
    f.render_widget(
        Paragraph::new(jog_lines(m, keys)).wrap(Wrap { trim: true }),
        parts[1],
    );
}

/// The hold-to-move keys under the joints: which joint they move, how to pick another, how a held key
/// stops on this terminal, and the jog under way.
fn jog_lines(m: &UiModel, keys: &KeyMap) -> Vec<Line<'static>> {
    let [plus, minus, next, prev] = super::jog::jog_keys(keys);
    let joint = super::jog::jog_joint(m);
    let key = |k: String| {
        Span::styled(
            format!(" {k} "),
            Style::default().add_modifier(Modifier::REVERSED),
        )
    };
    let jog = m
        .state
        .as_ref()
        .and_then(|s| s.job.as_ref())
        .filter(|j| j.name == "jog");
    let keys_line = |lead: Span<'static>| {
        Line::from(vec![
            lead,
            Span::raw(" "),
            key(plus),
            Span::raw("/"),
            key(minus),
            Span::raw(" move "),
            key(next),
            Span::raw("/"),
            key(prev),
            Span::raw(" joint"),
        ])
    };
    let hint = Line::styled(super::jog::release_hint(m), Style::default().fg(Color::DarkGray));
    match jog {
        Some(j) => vec![
            Line::styled(format!("JOGGING {}", jog_what(j)), jog_style()),
            hint,
        ],
        None => vec![
            keys_line(Span::styled(
                format!("jog {}", joint.name()),
                Style::default().add_modifier(Modifier::BOLD),
            )),
            hint,
        ],
    }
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
            serde_json::Value::Array(a) if a.iter().all(|x| x.is_number()) => {
                let items: Vec<String> = a
                    .iter()
                    .filter_map(|x| x.as_f64())
                    .map(|x| {
                        if x.fract() != 0.0 {
                            format!("{x:.3}")
                        } else {
                            format!("{x}")
                        }
                    })
                    .collect();
                out.push(Line::from(format!("{prefix}: [{}]", items.join(", "))))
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
    let learned = m.state.as_ref().map(|s| &s.learned);
    let has_figures = learned.is_some_and(|l| l.ik.is_some() || !l.modulation.is_empty());
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints(if has_figures {
            [Constraint::Percentage(45), Constraint::Percentage(55)]
        } else {
            [Constraint::Percentage(100), Constraint::Length(0)]
        })
        .split(area);
    loss_curves(f, rows[0], m);
    if let Some(l) = learned.filter(|_| has_figures) {
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(55), Constraint::Percentage(45)])
            .split(rows[1]);
        ik_histograms(f, cols[0], l.ik.as_ref());
        modulation_curves(f, cols[1], &l.modulation);
    }
}

fn loss_curves(f: &mut Frame, area: Rect, m: &UiModel) {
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
    // One chart per family: the inverse model (train and test), and the modulation nets (test RMSE of
    // each joint's net and its restarts, coloured by joint: the nets train side by side).
    let families: Vec<&str> = ["ik", "modulation"]
        .into_iter()
        .filter(|fam| m.loss.keys().any(|k| family(k) == *fam))
        .collect();
    let n = families.len().max(1) as u32;
    let cells = Layout::default()
        .direction(Direction::Horizontal)
        .constraints((0..n).map(|_| Constraint::Ratio(1, n)).collect::<Vec<_>>())
        .split(area);
    let joint_colors = [Color::Cyan, Color::Yellow, Color::Green, Color::Magenta];
    for (fam, cell) in families.iter().zip(cells.iter()) {
        let mut series: Vec<Series> = Vec::new();
        let mut best: Option<(f64, &str)> = None;
        let mut last_epoch = 0usize;
        for (net, curve) in m.loss.iter().filter(|(k, _)| family(k) == *fam) {
            let log = |v: f64| v.max(1e-12).log10();
            last_epoch = last_epoch.max(curve.last().map(|e| e.epoch).unwrap_or(0));
            if let Some(e) = curve.last() {
                if best.is_none_or(|(b, _)| e.test < b) {
                    best = Some((e.test, net.as_str()));
                }
            }
            let joint = net.strip_prefix("modulation.").unwrap_or(net);
            let joint = joint.split('#').next().unwrap_or(joint);
            let color = LEARNED_JOINTS
                .iter()
                .position(|j| j.name() == joint)
                .map(|i| joint_colors[i])
                .unwrap_or(Color::Yellow);
            if *fam == "ik" {
                series.push((
                    "train".into(),
                    Color::Cyan,
                    curve.iter().map(|e| (e.epoch as f64, log(e.train))).collect(),
                ));
            }
            let name = if *fam == "ik" {
                "test".to_string()
            } else {
                joint[1..].to_string()
            };
            series.push((
                name,
                color,
                curve.iter().map(|e| (e.epoch as f64, log(e.test))).collect(),
            ));
        }
        let xmax = (last_epoch as f64).max(1.0);
        let (lo, hi) = series
            .iter()
            .flat_map(|(_, _, d)| d.iter())
            .fold((f64::MAX, f64::MIN), |(lo, hi), (_, y)| (lo.min(*y), hi.max(*y)));
        let (lo, hi) = if lo > hi {
            (-1.0, 0.0)
        } else {
            (lo.floor(), hi.ceil().max(lo.floor() + 1.0))
        };
        let title = match (fam, best) {
            (&"ik", Some((b, _))) => format!("ik #{last_epoch} test RMSE {b:.4} rad"),
            (_, Some((b, net))) => format!(
                "modulation #{last_epoch} best test {b:.4} ({})",
                net.strip_prefix("modulation.").unwrap_or(net)
            ),
            _ => fam.to_string(),
        };
        let datasets: Vec<Dataset> = series
            .iter()
            .map(|(name, color, data)| {
                Dataset::default()
                    .name(name.clone())
                    .marker(symbols::Marker::Braille)
                    .graph_type(GraphType::Line)
                    .style(Style::default().fg(*color))
                    .data(data)
            })
            .collect();
        let chart = Chart::new(datasets)
            .legend_position(Some(ratatui::widgets::LegendPosition::TopRight))
            .hidden_legend_constraints((Constraint::Ratio(1, 3), Constraint::Ratio(2, 3)))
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

/// A named, coloured line of (x, y) points.
type Series = (String, Color, Vec<(f64, f64)>);

/// `ik` or `modulation`, from a net's name (`modulation.RElbowRoll#2`).
fn family(net: &str) -> &str {
    net.split('.').next().unwrap_or(net)
}

/// Merge neighbouring bins until they fit `width` columns (one column a bar).
fn fit_bins(counts: &[u64], width: usize) -> Vec<u64> {
    if width == 0 || counts.len() <= width {
        return counts.to_vec();
    }
    let per = counts.len().div_ceil(width);
    counts.chunks(per).map(|c| c.iter().sum()).collect()
}

/// Paper Fig. 3 (bottom): the inverse model's signed error per joint on the test split.
fn ik_histograms(f: &mut Frame, area: Rect, ik: Option<&softgrasp_engine::learned::IkNetSummary>) {
    let outer = block("IK error per joint, test split (Fig. 3)");
    let inner = outer.inner(area);
    f.render_widget(outer, area);
    let Some(ik) = ik else {
        f.render_widget(
            Paragraph::new("inverse model not trained yet").wrap(Wrap { trim: true }),
            inner,
        );
        return;
    };
    let n = ik.joints.len().max(1) as u32;
    let cells = Layout::default()
        .direction(Direction::Horizontal)
        .constraints((0..n).map(|_| Constraint::Ratio(1, n)).collect::<Vec<_>>())
        .split(inner);
    for (je, cell) in ik.joints.iter().zip(cells.iter()) {
        let h = &je.histogram;
        let inner_width = cell.width.saturating_sub(2) as usize;
        let bins = fit_bins(&h.counts, inner_width);
        // Widen the bars to fill the cell, so the histogram's centre (zero error) sits mid-cell.
        let bar_width = (inner_width / bins.len().max(1)).max(1) as u16;
        let bars: Vec<Bar> = bins
            .iter()
            .map(|c| Bar::default().value(*c).text_value(String::new()))
            .collect();
        let title = format!("{} ±{:.1}°", &je.joint.name()[1..], h.hi.to_degrees());
        let chart = BarChart::default()
            .block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(title)
                    .title_bottom(format!("rmse {:.1}°", je.rmse_rad.to_degrees())),
            )
            .bar_width(bar_width)
            .bar_gap(0)
            .bar_style(Style::default().fg(Color::Cyan))
            .data(BarGroup::default().bars(&bars));
        f.render_widget(chart, *cell);
    }
}

/// Paper Fig. 2: each modulation net's α over the babbled Δθ range.
fn modulation_curves(f: &mut Frame, area: Rect, nets: &[softgrasp_engine::learned::ModulationNetSummary]) {
    if nets.is_empty() {
        f.render_widget(
            Paragraph::new("modulation nets not trained yet")
                .block(block("modulation α(Δθ) (Fig. 2)"))
                .wrap(Wrap { trim: true }),
            area,
        );
        return;
    }
    let colors = [Color::Cyan, Color::Yellow, Color::Green, Color::Magenta];
    let series: Vec<Vec<(f64, f64)>> = nets
        .iter()
        .map(|n| n.curve.iter().map(|p| (p.delta.to_degrees(), p.alpha)).collect())
        .collect();
    let (mut xlo, mut xhi, mut ylo, mut yhi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in series.iter().flatten() {
        xlo = xlo.min(*x);
        xhi = xhi.max(*x);
        ylo = ylo.min(*y);
        yhi = yhi.max(*y);
    }
    if xlo > xhi {
        (xlo, xhi, ylo, yhi) = (-1.0, 1.0, -1.0, 1.0);
    }
    if yhi - ylo < 1e-9 {
        (ylo, yhi) = (ylo - 1.0, yhi + 1.0);
    }
    let datasets: Vec<Dataset> = nets
        .iter()
        .zip(series.iter())
        .zip(colors.iter().cycle())
        .map(|((n, s), c)| {
            Dataset::default()
                .name(n.joint.name()[1..].to_string())
                .marker(symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(*c))
                .data(s)
        })
        .collect();
    let chart = Chart::new(datasets)
        .block(block("modulation α vs Δθ° (Fig. 2)"))
        // α rises with Δθ, so the top left corner is empty.
        .legend_position(Some(ratatui::widgets::LegendPosition::TopLeft))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)))
        .x_axis(Axis::default().bounds([xlo, xhi]).labels(vec![
            Line::from(format!("{xlo:.0}")),
            Line::from(format!("{xhi:.0}°")),
        ]))
        .y_axis(Axis::default().bounds([ylo, yhi]).labels(vec![
            Line::from(format!("{ylo:.2}")),
            Line::from(format!("{yhi:.2}")),
        ]));
    f.render_widget(chart, area);
}

fn camera(f: &mut Frame, area: Rect, m: &UiModel) {
    let cols = camera_columns(area);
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
                let color = cube_colour(c.id, selected, target);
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
    match &m.frame {
        Some((_, t, frame)) => {
            // Room to spare (160x48): the schematic view with the cube outlines and the target stays
            // under the image (the state has no camera intrinsics to draw them on the image itself).
            let (image_area, schematic) = if cols[0].height >= 24 {
                let parts = Layout::default()
                    .direction(Direction::Vertical)
                    .constraints([Constraint::Percentage(65), Constraint::Percentage(35)])
                    .split(cols[0]);
                (parts[0], Some(parts[1]))
            } else {
                (cols[0], None)
            };
            let mut encoder = m.camera_image.borrow_mut();
            let protocol = encoder.as_ref().map(|e| e.protocol()).unwrap_or("halfblocks");
            let fps = 1.0 / m.frame_period.as_secs_f64();
            let title = format!(
                "camera frame {}x{} · t {t:.1} s · {protocol} ≤{fps:.0} fps",
                frame.width, frame.height
            );
            let b = block(&title);
            let inner = b.inner(image_area);
            f.render_widget(b, image_area);
            // The cubes outlined on the image itself, where the detector said where their markers are.
            let outlined = outline_cubes(frame, &cubes, inner.width, |id| cube_colour(id, selected, target));
            let frame = outlined.as_ref().unwrap_or(frame);
            let drawn = encoder
                .as_mut()
                .is_some_and(|e| e.render(*t, frame, inner, f.buffer_mut()));
            if !drawn {
                halfblocks(f.buffer_mut(), inner, frame);
            }
            if let Some(r) = schematic {
                f.render_widget(view, r);
            }
        }
        None => f.render_widget(view, cols[0]),
    }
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

fn tactile(f: &mut Frame, area: Rect, m: &UiModel) {
    let frame = m.state.as_ref().and_then(|s| s.tactile.clone());
    let Some(frame) = frame else {
        f.render_widget(
            Paragraph::new("no tactile data yet").block(block("tactile")),
            area,
        );
        return;
    };
    let proc = &m.layout.processing;
    if frame.filtered.len() != TACTILE_CHANNELS {
        f.render_widget(
            Paragraph::new(Line::styled(
                format!(
                    "frame has {} channels, expected {TACTILE_CHANNELS}: not shown",
                    frame.filtered.len()
                ),
                Style::default().fg(Color::Red),
            ))
            .block(block("tactile")),
            area,
        );
        return;
    }
    // Counts below baseline per channel (the board's baseline when it sends one).
    let deficit: Vec<f64> = (0..TACTILE_CHANNELS)
        .map(|ch| {
            let base = frame
                .baseline
                .as_ref()
                .and_then(|b| b.get(ch).copied())
                .unwrap_or(frame.filtered[ch]);
            base - frame.filtered[ch]
        })
        .collect();
    let map_width = if area.width >= 90 { area.width / 3 } else { 26 };
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Min(40), Constraint::Length(map_width)])
        .split(area);
    let width = (cols[0].width as usize).saturating_sub(34).clamp(8, 60);
    let thr = ((proc.touch_threshold / proc.full_scale) * width as f64).round() as usize;
    let mut lines = Vec::new();
    // Channels grouped by finger, in the layout's order of fingers.
    let mut fingers: Vec<&str> = Vec::new();
    for s in &m.layout.sensors {
        if !fingers.contains(&s.finger.as_str()) {
            fingers.push(&s.finger);
        }
    }
    for finger in &fingers {
        for s in m.layout.sensors.iter().filter(|s| s.finger == *finger) {
            let ch = s.channel;
            let Some(&d) = deficit.get(ch) else { continue };
            let n = ((d.max(0.0) / proc.full_scale).min(1.0) * width as f64).round() as usize;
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
            let touched = d >= proc.touch_threshold;
            let base = frame.filtered[ch] + d;
            lines.push(Line::from(vec![
                Span::raw(format!("{:>6} {ch:2} ", finger)),
                Span::styled(
                    bar,
                    Style::default().fg(if touched { Color::Yellow } else { Color::DarkGray }),
                ),
                Span::raw(format!(" {:4.0}/{base:4.0} Δ{d:4.0}", frame.filtered[ch])),
            ]));
        }
    }
    let title = format!(
        "tactile #{} · Δ below baseline · │ touch {:.0}",
        frame.seq, proc.touch_threshold
    );
    f.render_widget(Paragraph::new(lines).block(block(&title)), cols[0]);
    tactile_map(f, cols[1], m, &deficit);
}

/// The gripper seen along its approach axis (y right, z up, metres): each finger's three electrodes
/// drawn outward from the centre, proximal first, lit when touched, and the centre of stimulation of
/// eq. (9) as a cross.
fn tactile_map(f: &mut Frame, area: Rect, m: &UiModel, deficit: &[f64]) {
    use ratatui::widgets::canvas::{Canvas, Circle, Line as CLine};
    use softgrasp_engine::tactile::{centre_of_stimulation, ChannelStatus, Stimulation};
    let proc = &m.layout.processing;
    let normalised: Vec<f64> = deficit
        .iter()
        .map(|d| {
            if *d >= proc.touch_threshold {
                (d / proc.full_scale).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
        .collect();
    let status = vec![ChannelStatus::Ok; normalised.len()];
    let stim = centre_of_stimulation(&m.layout, &normalised, &status);
    let title = match stim {
        Stimulation::NoContact => "gripper: no contact".to_string(),
        Stimulation::Contact(c) => format!("centre y {:+.0} z {:+.0} mm", c.y_c * 1000.0, c.z_c * 1000.0),
    };
    // Where a sensor is drawn: its finger's direction in the y-z plane, pushed outward by its x along
    // the finger so the three electrodes of a finger do not sit on top of each other.
    let drawn = |p: [f64; 3]| -> (f64, f64) {
        let (y, z) = (p[1], p[2]);
        let r = (y * y + z * z).sqrt().max(1e-9);
        let out = 0.030 + p[0];
        (y / r * out, z / r * out)
    };
    let canvas = Canvas::default()
        .block(block(&title))
        .marker(symbols::Marker::Braille)
        .x_bounds([-0.06, 0.06])
        .y_bounds([-0.06, 0.06])
        .paint(|ctx| {
            for s in &m.layout.sensors {
                let (y, z) = drawn(s.position);
                let r = (y * y + z * z).sqrt().max(1e-9);
                ctx.draw(&CLine {
                    x1: y / r * 0.008,
                    y1: z / r * 0.008,
                    x2: y,
                    y2: z,
                    color: Color::DarkGray,
                });
            }
            ctx.layer();
            for s in &m.layout.sensors {
                let (y, z) = drawn(s.position);
                let d = deficit.get(s.channel).copied().unwrap_or(0.0);
                let touched = d >= proc.touch_threshold;
                ctx.draw(&Circle {
                    x: y,
                    y: z,
                    radius: 0.004 + 0.004 * (d.max(0.0) / proc.full_scale).min(1.0),
                    color: if touched { Color::Yellow } else { Color::Gray },
                });
            }
            if let Stimulation::Contact(c) = stim {
                ctx.layer();
                ctx.print(
                    c.y_c,
                    c.z_c,
                    Span::styled("✚", Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)),
                );
            }
        });
    f.render_widget(canvas, area);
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
            l.extend(summary_lines(
                &serde_json::to_value(&j.detail).unwrap_or_default(),
            ));
            l
        }
        None => vec![Line::from(
            "no task: g grasps straight through, G one step at a time",
        )],
    };
    if !m.task_phases.is_empty() {
        lines.push(Line::from(""));
        lines.push(Line::from(vec![
            Span::styled("phases ", Style::default().add_modifier(Modifier::BOLD)),
            Span::raw(m.task_phases.join(" → ")),
        ]));
    }
    if !m.reach_errors_cm.is_empty() {
        let errs: Vec<String> = m
            .reach_errors_cm
            .iter()
            .map(|e| e.map(|cm| format!("{cm:.1}")).unwrap_or_else(|| "unseen".into()))
            .collect();
        lines.push(Line::from(format!("reach error cm: {}", errs.join(", "))));
    }
    if let Some((step, action, plan)) = &m.task_plan {
        lines.push(Line::styled(
            format!("plan of step {step}: {action}"),
            Style::default().add_modifier(Modifier::BOLD),
        ));
        lines.extend(summary_lines(plan));
    }
    if let Some(outcome) = &m.task_outcome {
        let color = if outcome.starts_with("failed") {
            Color::Red
        } else {
            Color::Green
        };
        lines.push(Line::styled(
            format!("task {outcome}"),
            Style::default().fg(color),
        ));
    }
    if let Some(last) = m.state.as_ref().and_then(|s| s.last.as_ref()) {
        lines.push(Line::from(""));
        lines.push(Line::styled(
            "last result",
            Style::default().add_modifier(Modifier::BOLD),
        ));
        lines.extend(summary_lines(&last.to_json()));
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

fn play_state(r: &ReplayStatus) -> &'static str {
    if r.at_end && r.paused {
        "■ end (paused)"
    } else if r.at_end {
        "■ end"
    } else if r.paused {
        "⏸ paused"
    } else {
        "▶ playing"
    }
}

fn fmt_speed(x: f64) -> String {
    format!("{}x", (x * 100.0).round() / 100.0)
}

/// Column of time `t` on a timeline of `width` cells spanning `start..end`.
fn timeline_col(t: f64, start: f64, end: f64, width: usize) -> usize {
    let frac = if end > start {
        ((t - start) / (end - start)).clamp(0.0, 1.0)
    } else {
        1.0
    };
    (frac * width.saturating_sub(1) as f64).round() as usize
}

fn replay(f: &mut Frame, area: Rect, m: &UiModel) {
    let Some(r) = &m.replay else {
        f.render_widget(
            Paragraph::new(
                "live session: no recording is being replayed. Start `softgrasp replay SESSION` to review one.",
            )
            .block(block("replay"))
            .wrap(Wrap { trim: true }),
            area,
        );
        return;
    };
    let outer =
        Block::default()
            .borders(Borders::ALL)
            .title(format!("replay · {} ({})", r.session, r.mode_name()));
    let inner = outer.inner(area);
    f.render_widget(outer, area);
    let w = inner.width as usize;
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let pos = timeline_col(r.time, r.start, r.end, w);
    let bar: String = (0..w)
        .map(|i| match i.cmp(&pos) {
            std::cmp::Ordering::Less => '━',
            std::cmp::Ordering::Equal => '●',
            std::cmp::Ordering::Greater => '─',
        })
        .collect();
    // Marks: where several share a cell the rarer kind wins (an e-stop over a phase).
    let mut marks = vec![' '; w];
    let rank = |c: char| match c {
        '!' => 4,
        'x' => 3,
        '[' | ']' => 2,
        '|' => 1,
        _ => 0,
    };
    if let Some(ms) = &r.markers {
        for mk in ms.iter() {
            let c = timeline_col(mk.time, r.start, r.end, w);
            if let Some(cell) = marks.get_mut(c) {
                if rank(mk.kind.glyph()) >= rank(*cell) {
                    *cell = mk.kind.glyph();
                }
            }
        }
    }
    let start_label = format!("{:.2} s", r.start);
    let end_label = format!("{:.2} s", r.end);
    let gap = w.saturating_sub(start_label.len() + end_label.len());
    let mut lines = vec![
        Line::from(vec![
            Span::styled(play_state(r), bold),
            Span::raw(format!(
                "  {:.2} s / {:.2} s  ·  speed {}  ·  step {:.0} ms",
                r.time,
                r.end,
                fmt_speed(r.speed),
                r.period * 1000.0
            )),
        ]),
        Line::from(""),
        Line::styled(bar, Style::default().fg(Color::Cyan)),
        Line::from(marks.into_iter().collect::<String>()),
        Line::styled(
            format!("{start_label}{}{end_label}", " ".repeat(gap)),
            Style::default().fg(Color::DarkGray),
        ),
        Line::styled(
            "[ job start  ] job end  x failed  | task phase  ! e-stop",
            Style::default().fg(Color::DarkGray),
        ),
        Line::from(""),
    ];
    let room = (inner.height as usize).saturating_sub(lines.len() + 1);
    match &r.markers {
        None => lines.push(Line::from("recorded events: reading the session ...")),
        Some(ms) if ms.is_empty() => {
            lines.push(Line::from("recorded events: none (no task events recorded)"))
        }
        Some(ms) => {
            lines.push(Line::styled(format!("recorded events ({})", ms.len()), bold));
            // The last events passed and the next ones: at most half the room for what is behind.
            let passed = ms.partition_point(|mk| mk.time <= r.time + 1e-9);
            let behind = passed.min(room / 2).max(room.saturating_sub(ms.len() - passed));
            let first = passed.saturating_sub(behind);
            for (i, mk) in ms.iter().enumerate().skip(first).take(room) {
                let style = if i + 1 == passed {
                    bold
                } else if i >= passed {
                    Style::default().fg(Color::DarkGray)
                } else {
                    Style::default()
                };
                let here = if i + 1 == passed { "▸" } else { " " };
                lines.push(Line::styled(
                    format!("{here}{} {:8.2} s  {}", mk.kind.glyph(), mk.time, mk.label),
                    style,
                ));
            }
        }
    }
    f.render_widget(Paragraph::new(lines), inner);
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
    if let Some(line) = &m.prompt {
        let hint = "  enter runs · esc closes · ↑↓ history · ctrl-space e-stops";
        let text = Line::from(vec![
            Span::styled(format!(":{line}█"), Style::default().add_modifier(Modifier::BOLD)),
            Span::styled(hint, Style::default().fg(Color::DarkGray)),
        ]);
        f.render_widget(Paragraph::new(text), area);
        return;
    }
    let here: &[&str] = match m.tab {
        Tab::Babble => &["babble modulation", "babble ik", "pause", "resume", "cancel"],
        Tab::Train => &["train modulation", "train ik"],
        Tab::Camera => &["ui:pick-target"],
        Tab::Tactile => &[],
        Tab::Task => &["grasp", "grasp step", "step", "run", "abort", "release"],
        Tab::Replay if m.replay.is_none() => &[],
        Tab::Replay => &[
            "ui:replay-pause",
            "ui:replay-step",
            "ui:seek -1",
            "ui:seek +1",
            "ui:replay-slower",
            "ui:replay-faster",
            "ui:seek -10",
            "ui:seek +10",
            "ui:seek start",
            "ui:seek end",
        ],
    };
    let mut spans = Vec::new();
    for b in here.iter().chain(["ui:command", "ui:help", "ui:quit"].iter()) {
        let Ok(binding) = Binding::parse(b) else { continue };
        if let Some(k) = keys.key_for(&binding) {
            let label = match &binding {
                Binding::Ui(UiAction::PickTarget) => "pick".to_string(),
                Binding::Ui(UiAction::CommandLine) => "command".to_string(),
                Binding::Ui(UiAction::Replay(c)) => replay_label(c),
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

/// Short footer labels of the replay keys.
fn replay_label(c: &ReplayControl) -> String {
    match c {
        ReplayControl::TogglePause => "play/pause".into(),
        ReplayControl::Step => "step".into(),
        ReplayControl::Faster => "faster".into(),
        ReplayControl::Slower => "slower".into(),
        ReplayControl::SeekBy(d) => format!("{d:+} s"),
        ReplayControl::SeekStart => "start".into(),
        ReplayControl::SeekEnd => "end".into(),
        ReplayControl::SetSpeed(x) => format!("{x}x"),
        ReplayControl::SeekTo(t) => format!("to {t} s"),
    }
}

fn help(f: &mut Frame, area: Rect, keys: &KeyMap) {
    // The screen keys share one row (`123456  screens by number`), the rest one row each.
    let mut cells: Vec<[String; 2]> = Vec::new();
    let mut tab_keys = String::new();
    for (k, b) in &keys.keys {
        match b {
            Binding::Ui(UiAction::Tab(_)) if k.chars().count() == 1 => tab_keys.push_str(k),
            _ => cells.push([k.clone(), b.describe()]),
        }
    }
    if !tab_keys.is_empty() {
        cells.push([tab_keys, "screens by number".into()]);
    }
    // Two columns when one does not fit the height (80x24 holds 22 rows, the key map has more).
    let n = cells.len();
    let two = n + 2 > area.height as usize && area.width >= 70;
    let per_col = if two { n.div_ceil(2) } else { n };
    let w = area.width.min(if two { 140 } else { 70 });
    let h = area.height.min(per_col as u16 + 2);
    let r = Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    };
    let rows: Vec<Row> = (0..per_col)
        .map(|i| {
            let mut row: Vec<String> = cells[i].to_vec();
            if two {
                row.extend(cells.get(i + per_col).cloned().unwrap_or_default());
            }
            Row::new(row)
        })
        .collect();
    let widths: &[Constraint] = if two {
        &[
            Constraint::Length(10),
            Constraint::Fill(1),
            Constraint::Length(10),
            Constraint::Fill(1),
        ]
    } else {
        &[Constraint::Length(10), Constraint::Min(20)]
    };
    f.render_widget(Clear, r);
    f.render_widget(
        Table::new(rows, widths.to_vec()).block(block("keys (? closes)")),
        r,
    );
}

/// An RGB image in terminal cells: each cell shows two pixels stacked (`▀`, top in the foreground colour,
/// bottom in the background), sampled nearest-neighbour to fit the area at the image's aspect ratio. Works
/// on any true-colour terminal, SSH included; a frame of wrong size is skipped, not read past its end.
/// "JOINT DIRECTION" of a running jog job, from its snapshot.
fn jog_what(j: &softgrasp_engine::engine::JobInfo) -> String {
    match &j.detail {
        softgrasp_engine::summary::JobView::Jog(v) => format!("{} {}", v.joint.name(), v.direction),
        _ => "?".into(),
    }
}

/// How a running jog shows, in the header and on the Babbling screen: it moves the arm, so it stands out.
fn jog_style() -> Style {
    Style::default()
        .fg(Color::Black)
        .bg(Color::Yellow)
        .add_modifier(Modifier::BOLD)
}

/// One colour per cube on every camera view: the picked target, the highlighted one, the hand, others.
fn cube_colour(id: u32, selected: Option<u32>, target: Option<u32>) -> Color {
    if Some(id) == selected {
        Color::Green
    } else if Some(id) == target {
        Color::Yellow
    } else if id == HAND_CUBE_ID {
        Color::Cyan
    } else {
        Color::White
    }
}

/// A copy of `frame` with a box drawn around each cube whose markers the detector placed in it
/// (`image_box`), or None when there is none to draw. The lines are as thick as one terminal column's
/// worth of pixels at `columns` wide (at least 2), so half blocks, which sample one pixel a cell, keep them.
pub(crate) fn outline_cubes(
    frame: &softgrasp_engine::devices::Frame,
    cubes: &[softgrasp_engine::devices::CubeDetection],
    columns: u16,
    colour: impl Fn(u32) -> Color,
) -> Option<softgrasp_engine::devices::Frame> {
    let (w, h) = (frame.width as i64, frame.height as i64);
    let boxes: Vec<_> = cubes
        .iter()
        .filter_map(|c| c.image_box.map(|b| (c.id, b)))
        .filter(|(_, b)| b.iter().all(|v| v.is_finite()))
        .collect();
    if boxes.is_empty() || w == 0 || h == 0 || frame.rgb.len() < (w * h * 3) as usize {
        return None;
    }
    let thick = ((w as f64 / columns.max(1) as f64).ceil() as i64).max(2);
    let mut rgb = frame.rgb.as_ref().clone();
    for (id, [x0, y0, x1, y1]) in boxes {
        let [r, g, b] = match colour(id) {
            Color::Green => [0, 220, 0],
            Color::Yellow => [255, 220, 0],
            Color::Cyan => [0, 220, 255],
            _ => [255, 255, 255],
        };
        // A margin of one line width around the markers, clipped to the image.
        let clip = |v: f64, hi: i64| (v.round() as i64).clamp(0, hi - 1);
        let (x0, y0) = (clip(x0 - thick as f64, w), clip(y0 - thick as f64, h));
        let (x1, y1) = (clip(x1 + thick as f64, w), clip(y1 + thick as f64, h));
        let mut put = |x: i64, y: i64| {
            let i = ((y * w + x) * 3) as usize;
            rgb[i..i + 3].copy_from_slice(&[r, g, b]);
        };
        for y in y0..=y1 {
            for x in x0..=x1 {
                let edge = x - x0 < thick || x1 - x < thick || y - y0 < thick || y1 - y < thick;
                if edge {
                    put(x, y);
                }
            }
        }
    }
    Some(softgrasp_engine::devices::Frame {
        width: frame.width,
        height: frame.height,
        rgb: std::sync::Arc::new(rgb),
    })
}

fn halfblocks(buf: &mut ratatui::buffer::Buffer, area: Rect, frame: &softgrasp_engine::devices::Frame) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if w == 0 || h == 0 || frame.rgb.len() < w * h * 3 || area.width == 0 || area.height == 0 {
        return;
    }
    // Cells are about twice as tall as wide; two pixel rows a cell make them square.
    let scale = (area.width as f64 / w as f64).min(2.0 * area.height as f64 / h as f64);
    let cols = ((w as f64 * scale) as u16).clamp(1, area.width);
    let rows = ((h as f64 * scale / 2.0) as u16).clamp(1, area.height);
    let x0 = area.x + (area.width - cols) / 2;
    let pixel = |px: usize, py: usize| {
        let i = (py.min(h - 1) * w + px.min(w - 1)) * 3;
        Color::Rgb(frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2])
    };
    for cy in 0..rows {
        for cx in 0..cols {
            let px = (cx as f64 / scale) as usize;
            let top = ((2 * cy) as f64 / scale) as usize;
            let bottom = ((2 * cy + 1) as f64 / scale) as usize;
            if let Some(cell) = buf.cell_mut((x0 + cx, area.y + cy)) {
                cell.set_symbol("▀")
                    .set_fg(pixel(px, top))
                    .set_bg(pixel(px, bottom));
            }
        }
    }
}
