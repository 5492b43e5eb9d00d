//! Screen 5, Task: the grasp task's state, plan, alignment and timings as tables, its result, and the
//! joint angle traces.

use super::super::model::UiModel;
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Chart, Dataset, GraphType, Paragraph, Row, Table, Wrap};
use ratatui::Frame;
use softgrasp_engine::jobs::grasp::Planned;
use softgrasp_engine::joints::{Joint, LEARNED_JOINTS};
use softgrasp_engine::servo::Alignment;
use softgrasp_engine::summary::{GraspStage, GraspView, JobSummary, JobView};

/// What the task does inside its phase, for people.
fn stage_name(s: GraspStage) -> &'static str {
    match s {
        GraspStage::Starting => "starting",
        GraspStage::WaitingForStep => "waiting for step",
        GraspStage::Planned => "planned",
        GraspStage::Moving => "moving",
        GraspStage::Sensing => "sensing",
        GraspStage::Looking => "looking",
        GraspStage::Inflating => "inflating",
        GraspStage::Done => "done",
    }
}

/// Below this width the joint chart's legend uses the short joint names.
const SHORT_NAMES_BELOW: u16 = 70;

fn key_style() -> Style {
    Style::default().add_modifier(Modifier::BOLD)
}

/// `y +0.12 z -0.34 cm` (and `x` when `wide`), the tactile centre's offset from the gripper's.
fn alignment_text(a: &Alignment, wide: bool) -> String {
    let x = if wide {
        format!(", x {:+.2}", a.x_c * 100.0)
    } else {
        String::new()
    };
    format!(
        "y {:+.2} z {:+.2}{x} cm · {}",
        a.y_c * 100.0,
        a.z_c * 100.0,
        match (a.aligned, wide) {
            (true, _) => "aligned",
            (false, true) => "not aligned",
            (false, false) => "not yet",
        }
    )
}

pub fn task(f: &mut Frame, area: Rect, m: &UiModel) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints(if area.width >= 120 {
            [Constraint::Percentage(40), Constraint::Percentage(60)]
        } else {
            [Constraint::Percentage(50), Constraint::Percentage(50)]
        })
        .split(area);
    let outer = block("task");
    let inner = outer.inner(cols[0]);
    f.render_widget(outer, cols[0]);
    task_panel(f, inner, m);
    angle_chart(f, cols[1], m);
}

/// The left panel, top to bottom: what the task is doing (or how it ended), its target and alignment,
/// the plan, the timings, then the phases, reach errors and the last job's result as room allows.
fn task_panel(f: &mut Frame, area: Rect, m: &UiModel) {
    let width = area.width as usize;
    let wide = width >= 56;
    // The grasp task's typed view (a `servo` run has the same).
    let (job, view): (Option<_>, Option<&GraspView>) = match m.state.as_ref().and_then(|s| s.job.as_ref()) {
        Some(j) => match &j.detail {
            JobView::Grasp(g) => (Some(j), Some(&**g)),
            _ => (None, None),
        },
        None => (None, None),
    };
    let mut head: Vec<Line> = Vec::new();
    match (job, view) {
        (Some(j), Some(v)) => {
            let mut parts = vec![
                j.name.clone(),
                format!("phase {}", v.phase.name()),
                stage_name(v.stage).to_string(),
            ];
            if j.paused {
                parts.push("paused".into());
            }
            head.push(Line::styled(parts.join(" · "), key_style()));
        }
        _ => match (&m.task_outcome, m.state.as_ref().and_then(|s| s.job.as_ref())) {
            (Some(outcome), _) => {
                let color = if outcome.starts_with("failed") {
                    Color::Red
                } else {
                    Color::Green
                };
                head.push(Line::styled(
                    format!("task {outcome}"),
                    Style::default().fg(color),
                ));
            }
            (None, Some(other)) => head.push(Line::from(format!(
                "no task ({} running): g grasps, G steps",
                other.name
            ))),
            (None, None) => head.push(Line::from(
                "no task: g grasps straight through, G one step at a time",
            )),
        },
    }
    // Target, counters and alignment: a key/value table.
    let mut facts: Vec<(&str, String)> = Vec::new();
    if let Some(v) = view {
        let target = v
            .target_id
            .map(|id| format!("cube {id}"))
            .unwrap_or_else(|| "any cube in view".into());
        facts.push(("target", target));
        facts.push((
            "steps",
            format!("{} done ({} reach, {} servo)", v.steps, v.reaches, v.servo_steps),
        ));
    }
    // The latest plan: (step, action, Δθ and α of a CPG action, the alignment it was made on).
    let plan = m.task_plan.as_ref().map(|(step, action, p)| {
        let (joints, alignment) = match p {
            Planned::Reach { plan, .. } => (Some(plan), None),
            Planned::Servo { plan, alignment, .. } => (Some(plan), Some(*alignment)),
            Planned::Inflate { alignment } => (None, *alignment),
        };
        (*step, action.as_str(), joints, alignment)
    });
    let alignment = view
        .and_then(|v| v.alignment)
        .or_else(|| plan.as_ref().and_then(|p| p.3));
    if let Some(a) = &alignment {
        facts.push(("alignment", alignment_text(a, wide)));
    }
    let key_width = 9;
    let facts_table = Table::new(
        facts
            .iter()
            .map(|(k, v)| Row::new(vec![k.to_string(), v.clone()]))
            .collect::<Vec<_>>(),
        [Constraint::Length(key_width), Constraint::Fill(1)],
    )
    .column_spacing(1);
    // The plan: Δθ and α per learned joint, θ before and after.
    let full_names = width >= 48;
    let plan_table = plan.as_ref().map(|(step, action, joints, _)| {
        let Some(jp) = joints else {
            // Inflating moves no joint.
            return Table::new(
                vec![Row::new(vec![format!("#{step} {action}: no joint moves")])],
                [Constraint::Fill(1)],
            )
            .style(key_style());
        };
        let header = Row::new(vec![
            format!("#{step} {action}"),
            "Δθ°".to_string(),
            "α".to_string(),
            "θ → θ'°".to_string(),
        ])
        .style(key_style());
        let rows: Vec<Row> = LEARNED_JOINTS
            .iter()
            .enumerate()
            .map(|(i, j)| {
                Row::new(vec![
                    if full_names {
                        j.name().to_string()
                    } else {
                        joint_abbrev(*j).to_string()
                    },
                    format!("{:+.1}", jp.delta[i].to_degrees()),
                    format!("{:+.3}", jp.alpha[i]),
                    format!(
                        "{:.1} → {:.1}",
                        jp.theta_init[i].to_degrees(),
                        jp.theta_desired[i].to_degrees()
                    ),
                ])
            })
            .collect();
        let name_width = if full_names { 14 } else { 9 };
        Table::new(
            rows,
            [
                Constraint::Length(name_width),
                Constraint::Length(6),
                Constraint::Length(6),
                Constraint::Fill(1),
            ],
        )
        .header(header)
    });
    let plan_rows = plan
        .as_ref()
        .map(|p| if p.2.is_some() { 5 } else { 1 })
        .unwrap_or(0);
    // Timings: the engine's own when the task has ended, else from the phase events.
    let now = m.state.as_ref().map(|s| s.time).unwrap_or(0.0);
    let timings: Option<[Option<f64>; 4]> = if let Some(s) = m.task_seconds {
        Some([Some(s.reach), Some(s.servo), Some(s.grasp), s.total])
    } else if !m.task_phases.is_empty() {
        let spent = m.task_timings(now);
        let of = |name: &str| {
            spent
                .iter()
                .filter(|(p, _)| *p == name)
                .map(|(_, s)| *s)
                .reduce(|a, b| a + b)
        };
        let total = m.task_started.map(|t0| m.task_ended.unwrap_or(now) - t0);
        Some([of("reach"), of("servo"), of("grasp"), total])
    } else {
        None
    };
    let timings_table = timings.map(|t| {
        let cell = |s: Option<f64>| s.map(duration).unwrap_or_else(|| "–".into());
        Table::new(
            vec![Row::new(t.iter().map(|s| cell(*s)).collect::<Vec<_>>())],
            [Constraint::Fill(1); 4],
        )
        .header(Row::new(vec!["reach", "servo", "grasp", "total"]).style(key_style()))
    });
    // The rest, as room allows.
    let mut rest: Vec<Line> = Vec::new();
    if !m.task_phases.is_empty() {
        rest.push(Line::from(vec![
            Span::styled("phases ", key_style()),
            Span::raw(m.task_phases.join(" → ")),
        ]));
    }
    if !m.reach_errors_cm.is_empty() {
        let errs: Vec<String> = m
            .reach_errors_cm
            .iter()
            .map(|e| e.map(|cm| format!("{cm:.2}")).unwrap_or_else(|| "unseen".into()))
            .collect();
        rest.push(Line::from(format!("reach error cm: {}", errs.join(", "))));
    }
    if job.is_none() {
        last_lines(&mut rest, m);
    }
    let head_rows = head
        .iter()
        .map(|l| l.width().div_ceil(width.max(1)).max(1) as u16)
        .sum::<u16>();
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(head_rows),
            Constraint::Length(facts.len() as u16),
            Constraint::Length(plan_rows),
            Constraint::Length(if timings_table.is_some() { 2 } else { 0 }),
            Constraint::Min(0),
        ])
        .split(area);
    f.render_widget(Paragraph::new(head).wrap(Wrap { trim: true }), parts[0]);
    f.render_widget(facts_table, parts[1]);
    if let Some(t) = plan_table {
        f.render_widget(t, parts[2]);
    }
    if let Some(t) = timings_table {
        f.render_widget(t, parts[3]);
    }
    f.render_widget(Paragraph::new(rest).wrap(Wrap { trim: true }), parts[4]);
}

/// The last finished job's result as `key value` lines, with units.
fn last_lines(out: &mut Vec<Line<'static>>, m: &UiModel) {
    let Some(last) = m.state.as_ref().and_then(|s| s.last.as_ref()) else {
        return;
    };
    let mut rows: Vec<(&str, String)> = Vec::new();
    let mut warnings = 0;
    match last {
        JobSummary::Grasp(g) => {
            if let Some(s) = g.seconds.total {
                rows.push(("took", duration(s)));
            }
            rows.push(("ended in", g.phase.name().to_string()));
            if let Some(cm) = g.alignment_cm {
                rows.push(("alignment", format!("{cm:.2} cm off centre")));
            }
            rows.push((
                "actions",
                format!("{} ({} reach, {} servo)", g.actions, g.reaches, g.servo_steps),
            ));
            warnings = g.warnings.len();
        }
        JobSummary::Reach(r) => {
            rows.push(("took", duration(r.seconds)));
            if let Some(cm) = r.error_cm {
                rows.push(("error", format!("{cm:.2} cm")));
            }
            rows.push(("iterations", r.iterations.to_string()));
            if let Some(why) = &r.stopped_short {
                rows.push(("stopped", why.clone()));
            }
            warnings = r.warnings.len();
        }
        JobSummary::Move(mv) => {
            rows.push(("took", duration(mv.seconds)));
            rows.push((
                "joint error",
                format!("{:.1}° at most", mv.max_error_rad.to_degrees()),
            ));
            rows.push(("settled", if mv.settled { "yes" } else { "no" }.into()));
        }
        JobSummary::Jog(j) => {
            rows.push(("took", duration(j.seconds)));
            rows.push(("ended", j.ended.clone()));
        }
        JobSummary::Release(r) => {
            rows.push(("took", duration(r.seconds)));
            rows.push(("inflation", format!("{:.0}%", r.inflation * 100.0)));
        }
        JobSummary::ModulationBabble(b) => {
            rows.push(("kept", format!("{} samples", b.kept)));
            rows.push(("refused", format!("{} moves", b.refused)));
        }
        JobSummary::IkBabble(b) => {
            rows.push(("kept", format!("{} samples", b.kept)));
            rows.push(("moves", format!("{} ({} refused)", b.moves, b.refused)));
        }
        JobSummary::ModulationTraining(t) => {
            rows.push(("nets", t.joints.len().to_string()));
        }
        JobSummary::IkTraining(t) => {
            rows.push(("test error", format!("{:.2}° RMS", t.test_rmse.to_degrees())));
        }
        JobSummary::Loaded(l) => {
            rows.push(("from", l.dir.clone()));
            warnings = l.warnings.len();
        }
        JobSummary::Other(_) => {}
    }
    if warnings > 0 {
        rows.push(("warnings", warnings.to_string()));
    }
    out.push(Line::from(""));
    out.push(Line::styled(
        match &m.last_job {
            Some(job) => format!("last result: {job}"),
            None => "last result".to_string(),
        },
        key_style(),
    ));
    for (k, v) in rows {
        out.push(Line::from(format!("{k:<12}{v}")));
    }
}

/// The joints' angles over the last 20 s; short names in the legend when the chart is narrow, with what
/// they stand for under it.
fn angle_chart(f: &mut Frame, area: Rect, m: &UiModel) {
    let colors = [
        Color::Cyan,
        Color::Yellow,
        Color::Green,
        Color::Magenta,
        Color::Blue,
    ];
    let outer = block("joint angles, last 20 s (°)");
    let inner = outer.inner(area);
    f.render_widget(outer, area);
    let short = area.width < SHORT_NAMES_BELOW;
    // Narrow: the chart's own legend would hide the traces, so the key is a line under it, in the
    // traces' colours.
    let plot = if short {
        let legend = joint_legend(&Joint::ALL, inner.width as usize, |i| {
            Style::default().fg(colors[i % colors.len()])
        });
        let parts = Layout::default()
            .direction(Direction::Vertical)
            .constraints([Constraint::Min(0), Constraint::Length(legend.len() as u16)])
            .split(inner);
        f.render_widget(Paragraph::new(legend), parts[1]);
        parts[0]
    } else {
        inner
    };
    let t_end = m.joints.back().map(|(t, _)| *t).unwrap_or(0.0);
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
    let mut chart = Chart::new(datasets);
    if short {
        chart = chart.legend_position(None);
    }
    let chart = chart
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
    f.render_widget(chart, plot);
}
