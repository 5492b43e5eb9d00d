//! Screen 2, Training: loss curves per net, the IK error histograms (Fig. 3) and the modulation curves
//! (Fig. 2).

use super::super::model::UiModel;
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::symbols;
use ratatui::text::Line;
use ratatui::widgets::{
    Axis, Bar, BarChart, BarGroup, Block, Borders, Chart, Dataset, GraphType, Paragraph, Wrap,
};
use ratatui::Frame;
use softgrasp_engine::joints::{Joint, LEARNED_JOINTS};

/// Below this width the joints go by their short names (SP, SR, EY, ER) with a legend line under the
/// figures: the histograms' cells are too narrow for `ShoulderPitch` beside `ShoulderRoll`.
const FULL_NAMES_FROM: u16 = 120;

/// The learned joints' colours in the loss curves and the modulation curves (chain order).
const JOINT_COLOURS: [Color; 4] = [Color::Cyan, Color::Yellow, Color::Green, Color::Magenta];

pub fn train(f: &mut Frame, area: Rect, m: &UiModel) {
    let learned = m.state.as_ref().map(|s| &s.learned);
    let has_figures = learned.is_some_and(|l| l.ik.is_some() || !l.modulation.is_empty());
    let short = area.width < FULL_NAMES_FROM;
    let named = has_figures || m.loss.keys().any(|k| family(k) == "modulation");
    let area = if short && named {
        let legend = joint_legend(&LEARNED_JOINTS, area.width as usize, |i| {
            Style::default().fg(JOINT_COLOURS[i])
        });
        let parts = Layout::default()
            .direction(Direction::Vertical)
            .constraints([Constraint::Min(0), Constraint::Length(legend.len() as u16)])
            .split(area);
        f.render_widget(Paragraph::new(legend), parts[1]);
        parts[0]
    } else {
        area
    };
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints(if has_figures {
            [Constraint::Percentage(45), Constraint::Percentage(55)]
        } else {
            [Constraint::Percentage(100), Constraint::Length(0)]
        })
        .split(area);
    loss_curves(f, rows[0], m, short);
    if let Some(l) = learned.filter(|_| has_figures) {
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(55), Constraint::Percentage(45)])
            .split(rows[1]);
        ik_histograms(f, cols[0], l.ik.as_ref(), short);
        modulation_curves(f, cols[1], &l.modulation, short);
    }
}

/// A learned joint's name in the figures: without the arm's `R` (`ShoulderPitch`), or short.
fn figure_name(j: Joint, short: bool) -> String {
    if short {
        joint_abbrev(j).to_string()
    } else {
        j.name()[1..].to_string()
    }
}

fn loss_curves(f: &mut Frame, area: Rect, m: &UiModel, short: bool) {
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
            let index = LEARNED_JOINTS.iter().position(|j| j.name() == joint);
            let color = index.map(|i| JOINT_COLOURS[i]).unwrap_or(Color::Yellow);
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
                match index {
                    Some(i) => figure_name(LEARNED_JOINTS[i], short),
                    None => joint.to_string(),
                }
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
            (&"ik", Some((b, _))) => format!("ik #{last_epoch} test RMSE {:.2}°", b.to_degrees()),
            (_, Some((b, net))) => {
                // `modulation.RElbowRoll#2`: the joint (short when narrow) and the restart.
                let name = net.strip_prefix("modulation.").unwrap_or(net);
                let (joint, restart) = name.split_once('#').map_or((name, None), |(j, r)| (j, Some(r)));
                let joint = match LEARNED_JOINTS.iter().find(|j| j.name() == joint) {
                    Some(j) if short => joint_abbrev(*j).to_string(),
                    _ => joint.to_string(),
                };
                let restart = restart.map(|r| format!("#{r}")).unwrap_or_default();
                format!("modulation #{last_epoch} best test {b:.4} ({joint}{restart})")
            }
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
fn ik_histograms(
    f: &mut Frame,
    area: Rect,
    ik: Option<&softgrasp_engine::learned::IkNetSummary>,
    short: bool,
) {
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
        let title = format!("{} ±{:.1}°", figure_name(je.joint, short), h.hi.to_degrees());
        let chart = BarChart::default()
            .block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(title)
                    .title_bottom(if short {
                        format!("rms {:.1}", je.rmse_rad.to_degrees())
                    } else {
                        format!("rmse {:.1}°", je.rmse_rad.to_degrees())
                    }),
            )
            .bar_width(bar_width)
            .bar_gap(0)
            .bar_style(Style::default().fg(Color::Cyan))
            .data(BarGroup::default().bars(&bars));
        f.render_widget(chart, *cell);
    }
}

/// Paper Fig. 2: each modulation net's α over the babbled Δθ range.
fn modulation_curves(
    f: &mut Frame,
    area: Rect,
    nets: &[softgrasp_engine::learned::ModulationNetSummary],
    short: bool,
) {
    if nets.is_empty() {
        f.render_widget(
            Paragraph::new("modulation nets not trained yet")
                .block(block("modulation α(Δθ) (Fig. 2)"))
                .wrap(Wrap { trim: true }),
            area,
        );
        return;
    }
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
        .map(|(n, s)| {
            // The joint's colour, as in the loss curves and the legend line.
            let c = LEARNED_JOINTS
                .iter()
                .position(|j| *j == n.joint)
                .map_or(Color::White, |i| JOINT_COLOURS[i]);
            Dataset::default()
                .name(figure_name(n.joint, short))
                .marker(symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(c))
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
