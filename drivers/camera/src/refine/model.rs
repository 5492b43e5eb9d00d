//! Stage 2 of the refinement ([`super`]): the three-blurred-step model of an edge's mean profile, and
//! its fit.

use super::MAX_MODEL_PROFILE;

/// exp(-z²/2) and Φ(z), the standard normal CDF, from one exponential (Abramowitz & Stegun 7.1.26 erf,
/// |error| < 1.5e-7; the profile is 8-bit, so this is exact for the fit).
/// [`gauss_and_cdf`] from a table, linearly interpolated: within 3.1e-5 of it (1/64 steps over
/// |z| <= 8, the Gaussian's h²/8 bound; beyond, 0 and 0 or 1), under 0.01 grey level of the model. It
/// took 5.5 % off `detect_markers` on the bench frame (paired runs in one process) and moved no result
/// of the accuracy test by 0.01 mm.
fn gauss_and_cdf_fast(z: f64) -> (f64, f64) {
    let table = CDF_TABLE.get_or_init(|| {
        (0..=CDF_STEPS)
            .map(|k| gauss_and_cdf(-CDF_RANGE + k as f64 / CDF_PER_UNIT))
            .collect()
    });
    let u = (z + CDF_RANGE) * CDF_PER_UNIT;
    if u.is_nan() || u < 0.0 {
        return (0.0, 0.0);
    }
    // u >= 0 and finite here, so the truncation is floor.
    let k = u as usize;
    if k >= CDF_STEPS {
        return (0.0, 1.0);
    }
    let f = u - k as f64;
    let (a, b) = (table[k], table[k + 1]);
    (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f)
}

const CDF_RANGE: f64 = 8.0;
const CDF_PER_UNIT: f64 = 64.0;
const CDF_STEPS: usize = (2.0 * CDF_RANGE * CDF_PER_UNIT) as usize;
static CDF_TABLE: std::sync::OnceLock<Vec<(f64, f64)>> = std::sync::OnceLock::new();

fn gauss_and_cdf(z: f64) -> (f64, f64) {
    let g = (-0.5 * z * z).exp();
    let t = 1.0 / (1.0 + 0.3275911 * z.abs() * std::f64::consts::FRAC_1_SQRT_2);
    let poly =
        t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
    let erf = 1.0 - poly * g;
    (
        g,
        if z >= 0.0 {
            0.5 * (1.0 + erf)
        } else {
            0.5 * (1.0 - erf)
        },
    )
}

/// The edge model of a mean profile: intensity at offset x = c + Σ_j a_j Φ((x - e_j) / blur) for three
/// steps j: the border's inner edge (e_in, about a module inside; a_in < 0 where bits are white), the
/// marker edge (e_edge; a_edge > 0, black border to white margin) and the next edge outside (e_out: the
/// face's edge or a neighbouring marker; a_out ~ 0 when there is none in the window). The levels c and
/// a_j enter linearly, so for given positions and blur they are solved exactly (variable projection),
/// and Gauss-Newton moves the positions and blur.
struct EdgeModel<'a> {
    from: f64,
    step: f64,
    ys: &'a [f64],
}

/// Positions and blur of the edge model: [e_in, e_edge, e_out, ln blur].
type Shape = nalgebra::Vector4<f64>;

/// The model evaluated at one shape: its best levels and sum of squared residuals, and what the normal
/// equations for the shape then need.
struct Evaluation {
    /// The sum of squared residuals; infinite when the marker edge is not the dominant step.
    sse: f64,
    blur: f64,
    levels: nalgebra::Vector4<f64>,
    chol: nalgebra::Cholesky<f64, nalgebra::U4>,
    /// Φ, the density and z per point and step.
    cdf: [[f64; 3]; MAX_MODEL_PROFILE],
    pdf: [[f64; 3]; MAX_MODEL_PROFILE],
    z: [[f64; 3]; MAX_MODEL_PROFILE],
}

/// `m += v vᵀ`, the lower triangle computed and mirrored (vᵢvⱼ = vⱼvᵢ exactly, so this is the full
/// product's sum, for 10 products instead of 16).
fn add_outer(m: &mut nalgebra::Matrix4<f64>, v: &nalgebra::Vector4<f64>) {
    for i in 0..4 {
        for j in 0..=i {
            m[(i, j)] += v[i] * v[j];
        }
    }
}

fn mirror_lower(m: &mut nalgebra::Matrix4<f64>) {
    for i in 0..4 {
        for j in 0..i {
            m[(j, i)] = m[(i, j)];
        }
    }
}

impl EdgeModel<'_> {
    /// For `shape`: the best levels and the sum of squared residuals (levels solved exactly, see the
    /// struct). The normal equations are [`Self::normal_equations`]', apart: a trial step the fit
    /// rejects, and the last one it takes, need only this.
    fn evaluate(&self, shape: &Shape) -> Option<Evaluation> {
        let blur = shape[3].exp();
        let n = self.ys.len();
        // Φ and the density per point and step, kept for the sweeps after.
        let mut cdf = [[0.0; 3]; MAX_MODEL_PROFILE];
        let mut pdf = [[0.0; 3]; MAX_MODEL_PROFILE];
        let mut z = [[0.0; 3]; MAX_MODEL_PROFILE];
        let mut ata = nalgebra::Matrix4::<f64>::zeros();
        let mut atb = nalgebra::Vector4::<f64>::zeros();
        for k in 0..n {
            let x = self.from + k as f64 * self.step;
            for j in 0..3 {
                let zz = (x - shape[j]) / blur;
                let (g, c) = gauss_and_cdf_fast(zz);
                z[k][j] = zz;
                cdf[k][j] = c;
                // d/dz Φ = exp(-z²/2) / √(2π).
                pdf[k][j] = g * 0.398_942_280_401_432_7;
            }
            let row = nalgebra::Vector4::new(1.0, cdf[k][0], cdf[k][1], cdf[k][2]);
            add_outer(&mut ata, &row);
            atb += row * self.ys[k];
        }
        mirror_lower(&mut ata);
        // A little ridge: a step with next to no support in the window gets a small level, not a wild one.
        for j in 1..4 {
            ata[(j, j)] += 1e-6 * n as f64;
        }
        let chol = ata.cholesky()?;
        let lv = chol.solve(&atb);
        let mut sse = 0.0;
        for (c, &y) in cdf.iter().zip(self.ys) {
            let basis = nalgebra::Vector4::new(1.0, c[0], c[1], c[2]);
            let r = lv.dot(&basis) - y;
            sse += r * r;
        }
        // The marker edge's level must be the dominant dark-to-bright step, or this is not the edge.
        let edge = lv[2];
        let strongest = edge > 0.0 && edge > lv[1].abs() && edge > lv[3].abs();
        Some(Evaluation {
            sse: if strongest { sse } else { f64::INFINITY },
            blur,
            levels: lv,
            chol,
            cdf,
            pdf,
            z,
        })
    }

    /// The Gauss-Newton normal equations (JᵀJ, Jᵀr) for the shape of `e` (levels held at their best:
    /// the residuals' gradient w.r.t. the shape is exact there, and JᵀJ is the usual approximation).
    fn normal_equations(&self, e: &Evaluation) -> (nalgebra::Matrix4<f64>, Shape) {
        let Evaluation {
            blur,
            levels: lv,
            chol,
            cdf,
            pdf,
            z,
            ..
        } = e;
        let n = self.ys.len();
        // The residuals' derivatives w.r.t. the shape, levels held: D (n x 4). Variable projection's
        // Jacobian (Kaufman's form) is D with its part in the span of the basis A removed,
        // D - A (AᵀA)⁻¹ AᵀD: a shift of an edge that a change of levels could imitate is no shift.
        let mut rows = [Shape::zeros(); MAX_MODEL_PROFILE];
        let mut atd = nalgebra::Matrix4::<f64>::zeros();
        let mut jtr = Shape::zeros();
        for k in 0..n {
            let basis = nalgebra::Vector4::new(1.0, cdf[k][0], cdf[k][1], cdf[k][2]);
            let r = lv.dot(&basis) - self.ys[k];
            let row = &mut rows[k];
            for j in 0..3 {
                row[j] = -lv[1 + j] * pdf[k][j] / blur;
                row[3] -= lv[1 + j] * pdf[k][j] * z[k][j];
            }
            atd += basis * row.transpose();
            // The residuals are orthogonal to the basis at the best levels, so Jᵀr needs no projection.
            jtr += *row * r;
        }
        let coef = chol.solve(&atd);
        let mut jtj = nalgebra::Matrix4::<f64>::zeros();
        for k in 0..n {
            let basis = nalgebra::Vector4::new(1.0, cdf[k][0], cdf[k][1], cdf[k][2]);
            let projected = rows[k] - coef.transpose() * basis;
            add_outer(&mut jtj, &projected);
        }
        mirror_lower(&mut jtj);
        (jtj, jtr)
    }
}

/// The marker edge's offset in a mean edge profile (offsets `from + k * step`, dark inside at negative
/// offsets; offset 0 is the stage-1 line), by the three-step model; None when it finds no dark-to-bright
/// edge within `0.6 * module` of the line that is stronger than the steps beside it.
pub(super) fn fit_marker_edge(from: f64, step: f64, ys: &[f64], module: f64) -> Option<f64> {
    let last = from + (ys.len() - 1) as f64 * step;
    let model = EdgeModel { from, step, ys };
    // Keep the steps in order and apart (0.3 module), the marker edge near the line, the outer step
    // inside the window, the blur physical.
    let project = |s: &mut Shape| {
        s[1] = s[1].clamp(-0.6 * module, 0.6 * module);
        s[0] = s[0].clamp(from - module, s[1] - 0.3 * module);
        s[2] = s[2].clamp(s[1] + 0.3 * module, last + 2.0 * module);
        s[3] = s[3].clamp(0.25f64.ln(), 3.0f64.ln());
    };
    // Start: the inner edge a module in, the marker edge on the line, an outer edge a module out, 0.8 px.
    // (Starting the other two where the profile falls most steeply changed nothing: 3.3 iterations on
    // average either way.)
    let mut shape = Shape::new(-module, 0.0, module.min(last), 0.8f64.ln());
    let mut at = model.evaluate(&shape)?;
    let mut lambda = 1e-3;
    for _ in 0..MODEL_ITERATIONS {
        let (jtj, jtr) = model.normal_equations(&at);
        let mut next = None;
        for _ in 0..4 {
            let mut m = jtj;
            for j in 0..4 {
                // Marquardt's scaling, with a floor for a position the profile does not constrain.
                m[(j, j)] += lambda * jtj[(j, j)].max(1e-9) + 1e-12;
            }
            if let Some(ch) = m.cholesky() {
                let mut t = shape - ch.solve(&jtr);
                project(&mut t);
                if let Some(e) = model.evaluate(&t).filter(|e| e.sse < at.sse) {
                    next = Some((t, e));
                    break;
                }
            }
            lambda *= 10.0;
        }
        let Some((t, e)) = next else { break };
        let moved = (t[1] - shape[1]).abs();
        (shape, at) = (t, e);
        lambda = (lambda * 0.1).max(1e-9);
        if moved < MODEL_TOLERANCE_PX {
            break;
        }
    }
    let sse = at.sse;
    (sse.is_finite() && shape[1].abs() < 0.6 * module).then_some(shape[1])
}

/// Gauss-Newton iterations of the edge model at most, and the marker edge's move that ends them: it
/// starts a few tenths of a pixel from the answer (the stage-1 line).
const MODEL_ITERATIONS: usize = 5;
const MODEL_TOLERANCE_PX: f64 = 2e-3;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_normal_table_matches_the_formula() {
        let mut worst: f64 = 0.0;
        for k in -1000..=1000 {
            let z = k as f64 * 0.0097;
            let (g, c) = gauss_and_cdf(z);
            let (tg, tc) = gauss_and_cdf_fast(z);
            worst = worst.max((g - tg).abs()).max((c - tc).abs());
        }
        assert!(worst < 3.1e-5, "table off by {worst}");
        assert_eq!(gauss_and_cdf_fast(-9.0), (0.0, 0.0));
        assert_eq!(gauss_and_cdf_fast(9.0), (0.0, 1.0));
        assert_eq!(gauss_and_cdf_fast(f64::NAN), (0.0, 0.0));
    }
}
