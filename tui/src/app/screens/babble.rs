//! Screen 1, Babbling: the running job's progress, the data and models, the joints and the jog keys.

use super::super::keymap::KeyMap;
use super::super::model::{BabbleTrack, UiModel};
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Gauge, Paragraph, Row, Table, Wrap};
use ratatui::Frame;
use softgrasp_engine::command::BabbleKind;
use softgrasp_engine::engine::JobInfo;
use softgrasp_engine::event::BabbleSampleData;
use softgrasp_engine::joints::{Joint, LEARNED_JOINTS, RIGHT_ARM};
use softgrasp_engine::learned::{LearnedSummary, LearningConfig};
use softgrasp_engine::summary::JobView;

/// Simulated seconds one modulation-babbling action takes on the simulator with the default CPG and
/// settling: the CPG's 0.75 s motion and 0.1 s release, less when the arm settles early (the default 300
/// actions took 236 s of simulated time, `softgrasp run` of `babble modulation`, default seeds). An estimate.
pub const MODULATION_ACTION_SECONDS: f64 = 0.8;
/// Simulated seconds per kept IK-babbling sample: a move, a look, and the moves that gave no sample
/// (1,000 samples took 1,028 s of simulated time in 1,284 moves the same way). An estimate.
pub const IK_SAMPLE_SECONDS: f64 = 1.03;

/// Inner width of the joints table from which the joints' full names fit beside the numbers.
const FULL_NAMES_FROM: u16 = 56;

fn joints_table(m: &UiModel, width: u16) -> Table<'static> {
    let arm = m.state.as_ref().and_then(|s| s.arm);
    let jog_joint = super::super::jog::jog_joint(m);
    let full = width >= FULL_NAMES_FROM;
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
            let name = if full {
                spec.joint.name()
            } else {
                joint_abbrev(spec.joint)
            };
            Row::new(vec![
                format!("{mark}{name}"),
                fmt_deg(meas),
                fmt_deg(cmd),
                format!("{:.0}..{:.0}", spec.min.to_degrees(), spec.max.to_degrees()),
                bar,
            ])
            .style(style)
        })
        .collect();
    let (name_width, number_width) = if full { (16, 8) } else { (3, 7) };
    Table::new(
        rows,
        [
            Constraint::Length(name_width),
            Constraint::Length(number_width),
            Constraint::Length(number_width),
            Constraint::Length(if full { 10 } else { 9 }),
            Constraint::Min(8),
        ],
    )
    .header(
        Row::new(vec![
            if full { " joint" } else { " jt" },
            "meas°",
            "cmd°",
            "limits°",
            "position",
        ])
        .style(Style::default().add_modifier(Modifier::BOLD)),
    )
}

pub fn babble(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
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
                    .map(|s| format!(" · ~{} left", duration(s)))
                    .unwrap_or_default()
            ),
        ),
        Some(j) => (0.0, format!("{} running", j.name)),
        None if left[0].width >= 46 => (0.0, "no job: m babbles modulation, i babbles IK".into()),
        None => (0.0, "idle: m babbles modulation, i IK".into()),
    };
    f.render_widget(
        Gauge::default()
            .block(block("progress"))
            .ratio(ratio)
            .label(label),
        left[0],
    );
    let data = block("data and models");
    let width = data.inner(left[1]).width as usize;
    f.render_widget(
        Paragraph::new(data_lines(m, width))
            .block(data)
            .wrap(Wrap { trim: true }),
        left[1],
    );
    let b = block("joints");
    let inner = b.inner(cols[1]);
    f.render_widget(b, cols[1]);
    let legend = if inner.width >= FULL_NAMES_FROM {
        Vec::new()
    } else {
        joint_legend(&Joint::ALL, inner.width as usize, |_| {
            Style::default().fg(Color::DarkGray)
        })
    };
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Min(6),
            Constraint::Length(legend.len() as u16),
            Constraint::Length(3),
        ])
        .split(inner);
    f.render_widget(joints_table(m, inner.width), parts[0]);
    f.render_widget(Paragraph::new(legend), parts[1]);
    f.render_widget(
        Paragraph::new(jog_lines(m, keys)).wrap(Wrap { trim: true }),
        parts[2],
    );
}

/// "data and models": the babble under way (its counters, each joint's samples, the last sample), then
/// what has been learned; on the simulator with nothing learned, how to start.
fn data_lines(m: &UiModel, width: usize) -> Vec<Line<'static>> {
    let job = m.state.as_ref().and_then(|s| s.job.as_ref());
    let mut out = Vec::new();
    let running = job.filter(|j| matches!(j.detail, JobView::ModulationBabble(_) | JobView::IkBabble(_)));
    if let Some(j) = running {
        babble_lines(&mut out, j, &m.babble, width);
        out.push(Line::from(""));
    } else if let Some(kind) = m.babble.kind {
        // The babble just run: what it gave, until the next one starts.
        let what = match kind {
            BabbleKind::Modulation => "modulation",
            BabbleKind::Ik => "IK",
        };
        out.push(bold(format!("last {what} babble")));
        joint_lines(&mut out, kind, &m.babble, None, width);
        out.push(Line::from(""));
    }
    let Some(s) = m.state.as_ref() else {
        return out;
    };
    let nothing = s.learned.modulation_samples == 0
        && s.learned.ik_samples == 0
        && !s.learned.modulation_trained
        && !s.learned.ik_trained;
    match m.sim_speed {
        // A newcomer's first look: what to do matters more than four lines of zeros.
        Some(speed) if nothing && running.is_none() => {
            out.push(Line::from("nothing learned yet."));
            newcomer_lines(&mut out, m.shipped_models.as_deref(), speed);
        }
        _ => learned_lines(&mut out, &s.learned),
    }
    out
}

/// A babble under way, from its typed view: the counters, each joint's samples (the view's own count
/// for modulation, the range babbled from the samples seen for IK) and the last sample.
fn babble_lines(out: &mut Vec<Line<'static>>, j: &JobInfo, track: &BabbleTrack, width: usize) {
    let (kind, parts, now) = match &j.detail {
        JobView::ModulationBabble(v) => (
            BabbleKind::Modulation,
            vec![
                format!("kept {}", v.kept),
                format!("dropped {}", v.dropped),
                format!("refused {}", v.refused),
            ],
            BabbleTrack {
                kind: Some(BabbleKind::Modulation),
                kept: v.per_joint.map(|n| n as u64),
                span: track.span,
                last: v.last.map(BabbleSampleData::Modulation),
            },
        ),
        JobView::IkBabble(v) => {
            let ambiguous = if v.resolved_to_other > 0 {
                format!(
                    "ambiguous {} ({} to the other pose)",
                    v.ambiguous, v.resolved_to_other
                )
            } else {
                format!("ambiguous {}", v.ambiguous)
            };
            (
                BabbleKind::Ik,
                vec![
                    format!("kept {}", v.kept),
                    format!("moves {}", v.moves),
                    format!("refused {}", v.refused),
                    format!("unseen {}", v.undetected),
                    ambiguous,
                ],
                BabbleTrack {
                    kind: Some(BabbleKind::Ik),
                    kept: track.kept,
                    span: track.span,
                    last: v.last.map(BabbleSampleData::Ik),
                },
            )
        }
        _ => return,
    };
    let (what, unit) = match kind {
        BabbleKind::Modulation => ("babble modulation", "actions"),
        BabbleKind::Ik => ("babble ik", "samples kept"),
    };
    out.push(bold(format!("{what}: {}/{} {unit}", j.done, j.total)));
    out.push(Line::from(parts.join(" · ")));
    joint_lines(out, kind, &now, Some(j.total), width);
}

/// Per learned joint: modulation, the samples kept (a bar out of the actions); IK, the angles babbled so
/// far. Then the last sample.
fn joint_lines(
    out: &mut Vec<Line<'static>>,
    kind: BabbleKind,
    track: &BabbleTrack,
    total: Option<u64>,
    width: usize,
) {
    let name_width = if width >= 40 { 14 } else { 2 };
    let label = |j: Joint| format!("{:<name_width$}", joint_label(j, name_width));
    match kind {
        BabbleKind::Modulation => {
            for (i, j) in LEARNED_JOINTS.iter().enumerate() {
                let kept = track.kept[i];
                let Some(total) = total else {
                    // The babble has ended: what each joint got.
                    out.push(Line::from(format!("{} {kept} samples kept", label(*j))));
                    continue;
                };
                let count = format!(" {kept}/{total}");
                let room = width.saturating_sub(name_width + 1 + count.len()).min(30);
                let filled = if total > 0 {
                    ((kept as f64 / total as f64).min(1.0) * room as f64).round() as usize
                } else {
                    0
                };
                out.push(Line::from(vec![
                    Span::raw(format!("{} ", label(*j))),
                    Span::styled("█".repeat(filled), Style::default().fg(Color::Cyan)),
                    Span::styled(
                        "░".repeat(room - filled.min(room)),
                        Style::default().fg(Color::DarkGray),
                    ),
                    Span::raw(count),
                ]));
            }
        }
        BabbleKind::Ik => {
            for (i, j) in LEARNED_JOINTS.iter().enumerate() {
                let span = match track.span[i] {
                    Some((lo, hi)) => format!("{:.1} .. {:.1}°", lo.to_degrees(), hi.to_degrees()),
                    None => "no sample yet".into(),
                };
                out.push(Line::from(format!("{} {span}", label(*j))));
            }
        }
    }
    match track.last {
        Some(BabbleSampleData::Modulation(s)) => out.push(Line::from(format!(
            "last {}: α {:+.3} → Δθ {} from {}",
            joint_label(s.joint, if width >= 40 { 14 } else { 2 }),
            s.alpha,
            deg(s.delta),
            deg(s.theta_init)
        ))),
        Some(BabbleSampleData::Ik(s)) => {
            let angles: Vec<String> = LEARNED_JOINTS
                .iter()
                .zip(s.joints)
                .map(|(j, a)| format!("{} {:.1}", joint_abbrev(*j), a.to_degrees()))
                .collect();
            out.push(Line::from(format!("last: {}°", angles.join(" "))));
            out.push(Line::from(format!("  hand at {}", cm3(s.pose.position))));
        }
        None => {}
    }
}

/// What has been learned: the data sets, the nets and their test errors, where samples go.
fn learned_lines(out: &mut Vec<Line<'static>>, l: &LearnedSummary) {
    out.push(Line::from(format!(
        "data: {} modulation, {} IK samples",
        l.modulation_samples, l.ik_samples
    )));
    // The figures come with a training run; models loaded from a folder are trained all the same.
    let worst = l
        .modulation
        .iter()
        .map(|n| n.delta_error.rmse_rad)
        .reduce(f64::max);
    let modulation = match (l.modulation_trained, worst) {
        (true, Some(w)) => format!("trained, Δθ error ≤ {:.2}° RMS", w.to_degrees()),
        (true, None) => "trained".to_string(),
        (false, _) => "not trained".to_string(),
    };
    out.push(Line::from(format!("modulation nets: {modulation}")));
    let ik = match (&l.ik, l.ik_trained) {
        (Some(ik), _) => format!(
            "trained on {} samples, test error {:.2}° RMS",
            ik.samples,
            ik.test_rmse.to_degrees()
        ),
        (None, true) => "trained".into(),
        (None, false) => "not trained".into(),
    };
    out.push(Line::from(format!("inverse model: {ik}")));
    out.push(Line::styled(
        match &l.data_dir {
            Some(d) => format!("samples saved to {d}"),
            None => "samples in memory only (save DIR keeps them)".into(),
        },
        Style::default().fg(Color::DarkGray),
    ));
}

/// On the simulator with nothing learned: the shipped models grasp at once, and how long babbling from
/// scratch takes at this `--sim-speed` (an estimate from the default sample counts).
fn newcomer_lines(out: &mut Vec<Line<'static>>, shipped: Option<&str>, speed: f64) {
    let key = Style::default().add_modifier(Modifier::BOLD);
    if let Some(load) = shipped {
        out.push(Line::from(vec![
            Span::raw("Grasp now with the shipped models: "),
            Span::styled(format!(":{load}"), key),
            Span::raw(", then "),
            Span::styled("g", key),
            Span::raw("."),
        ]));
    }
    let config = LearningConfig::default();
    let modulation = config.modulation_samples as f64 * MODULATION_ACTION_SECONDS;
    let ik = config.ik_samples as f64 * IK_SAMPLE_SECONDS;
    let speed = if speed > 0.0 { speed } else { 1.0 };
    let at = if (speed - 1.0).abs() < f64::EPSILON {
        "in real time".to_string()
    } else {
        format!("at --sim-speed {speed}")
    };
    out.push(Line::from(vec![
        Span::raw("Babbling your own: "),
        Span::styled("m", key),
        Span::raw(format!(" ≈ {}, then ", duration(modulation / speed))),
        Span::styled("i", key),
        Span::raw(format!(
            " ≈ {} {at} (estimate for {} actions and {} samples); ",
            duration(ik / speed),
            config.modulation_samples,
            config.ik_samples
        )),
        Span::styled("M", key),
        Span::raw(" and "),
        Span::styled("I", key),
        Span::raw(" then train."),
    ]));
}

/// The hold-to-move keys under the joints: which joint they move, how to pick another, how a held key
/// stops on this terminal, and the jog under way.
fn jog_lines(m: &UiModel, keys: &KeyMap) -> Vec<Line<'static>> {
    let [plus, minus, next, prev] = super::super::jog::jog_keys(keys);
    let joint = super::super::jog::jog_joint(m);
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
    let hint = Line::styled(
        super::super::jog::release_hint(m),
        Style::default().fg(Color::DarkGray),
    );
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
