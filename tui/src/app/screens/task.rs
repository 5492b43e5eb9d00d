//! Screen 5, Task: the grasp task's state, plan and result, and the joint angle traces.

use super::super::model::UiModel;
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Chart, Dataset, GraphType, Paragraph, Wrap};
use ratatui::Frame;
use softgrasp_engine::joints::Joint;

pub fn task(f: &mut Frame, area: Rect, m: &UiModel) {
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
    angle_chart(f, cols[1], m);
}

/// Below this width the joint chart's legend uses the short joint names.
const SHORT_NAMES_BELOW: u16 = 70;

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
