//! Robust Gauss–Newton registration of a sweep to the local map on SE(3) (methods.md §B.4).

use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;
use spatial::Pose;

use crate::config::Residual;
use crate::voxel_map::Candidates;
use crate::{Point, VoxelMap};

/// How well the scene constrains the motion, from the point-to-plane normal matrix
/// `H = Σ Jᵀ J`, `J = [nᵀ, (p × n)ᵀ]`, over the final correspondences on planar voxels, divided by
/// their count.
///
/// With unit normals the translation block's trace is 1: an isotropic scene gives a smallest
/// translation eigenvalue near 1/3, a single wall or a tunnel gives ≈ 0 along the unconstrained
/// direction. The rotation block is in m² (lever arm squared).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Degeneracy {
    /// Smallest eigenvalue of the translation block (dimensionless, in [0, 1/3]).
    pub translation_min_eig: f64,
    /// Smallest eigenvalue of the rotation block, m².
    pub rotation_min_eig_m2: f64,
    /// Unit direction (sensor frame of the map) of the weakest translation.
    pub weakest_translation_axis: [f64; 3],
    /// Number of correspondences with a plane normal that entered `H`.
    pub samples: usize,
}

impl Degeneracy {
    /// Below this smallest translation eigenvalue a scene counts as degenerate: fewer than
    /// about 1 in 50 plane normals pull along the weakest direction.
    pub const TRANSLATION_THRESHOLD: f64 = 0.02;

    /// Whether the scene leaves a translation direction nearly unconstrained.
    #[must_use]
    pub fn is_degenerate(&self) -> bool {
        self.samples < 6 || self.translation_min_eig < Self::TRANSLATION_THRESHOLD
    }
}

/// The result of aligning one sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// `map_from_sensor`.
    pub map_from_sensor: Pose,
    /// Gauss–Newton iterations run.
    pub iterations: usize,
    /// Whether the update fell below the convergence threshold before the iteration cap.
    pub converged: bool,
    /// Correspondences in the final iteration.
    pub correspondences: usize,
    /// The degeneracy measure of the final iteration.
    pub degeneracy: Degeneracy,
}

/// Iterations after which a non-final annealing stage hands over to the next, narrower kernel.
const MAX_STAGE_ITERATIONS: usize = 30;

/// Settings of one registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationParams {
    /// Correspondences farther than this are ignored, metres (3σ).
    pub max_correspondence_m: f64,
    /// Geman–McClure kernel scale to start from (σ).
    pub kernel_scale: f64,
    /// After convergence, the kernel is halved and Gauss–Newton resumed until the kernel reaches
    /// this floor (graduated non-convexity: a wide kernel finds the basin, a narrow one the
    /// minimum). A floor at or above `kernel_scale` gives KISS-ICP's single stage.
    pub kernel_floor: f64,
    /// Residual.
    pub residual: Residual,
    /// Weight of point-to-point residuals on non-planar voxels in point-to-plane mode.
    pub point_weight: f64,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Stop when `|dx|` falls below this.
    pub convergence: f64,
}

#[derive(Clone, Copy)]
struct Normal {
    h: Matrix6<f64>,
    g: Vector6<f64>,
    h_plane: Matrix6<f64>,
    n: usize,
    n_plane: usize,
}

impl Normal {
    fn zero() -> Self {
        Self {
            h: Matrix6::zeros(),
            g: Vector6::zeros(),
            h_plane: Matrix6::zeros(),
            n: 0,
            n_plane: 0,
        }
    }
    fn add(mut self, o: Self) -> Self {
        self.h += o.h;
        self.g += o.g;
        self.h_plane += o.h_plane;
        self.n += o.n;
        self.n_plane += o.n_plane;
        self
    }
}

/// Source points per parallel task: small enough that a few thousand points split evenly over
/// the threads (1024 left one of two threads with 40 % more work on a 3 500-point sweep).
const CHUNK: usize = 256;

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Aligns `source` (sensor frame) to `map`, starting from `guess` (`map_from_sensor`).
/// An empty map returns the guess unchanged, not converged.
#[must_use]
pub fn register(source: &[Point], map: &VoxelMap, guess: &Pose, params: &RegistrationParams) -> Registration {
    let mut result = Registration {
        map_from_sensor: *guess,
        iterations: 0,
        converged: false,
        correspondences: 0,
        degeneracy: Degeneracy::default(),
    };
    if map.is_empty() || source.is_empty() {
        return result;
    }
    let mut moved: Vec<Point> = source
        .iter()
        .map(|p| guess * nalgebra::Point3::from(*p))
        .map(|p| p.coords)
        .collect();
    let mut icp = Pose::identity();
    let mut kernel = params.kernel_scale;
    let mut stage_iterations = 0;
    // Per source point, the map voxels around it, kept across iterations.
    let mut caches: Vec<Option<Candidates<'_>>> = vec![None; moved.len()];
    for it in 0..params.max_iterations {
        let sys = moved
            .par_chunks(CHUNK)
            .zip(caches.par_chunks_mut(CHUNK))
            .map(|(chunk, cache)| {
                let mut acc = Normal::zero();
                for (s, c) in chunk.iter().zip(cache.iter_mut()) {
                    let Some(nb) = map.nearest_cached(s, params.max_correspondence_m, c) else {
                        continue;
                    };
                    let r3 = s - nb.point;
                    let sxn = nb.normal.map(|n| (s.cross(&n), n));
                    if let Some((sxn, n)) = sxn {
                        let j = Vector6::new(n.x, n.y, n.z, sxn.x, sxn.y, sxn.z);
                        acc.h_plane += j * j.transpose();
                        acc.n_plane += 1;
                    }
                    match (params.residual, sxn) {
                        (Residual::PointToPlane, Some((sxn, n))) => {
                            let r = n.dot(&r3);
                            let w = kernel * kernel / (kernel + r * r).powi(2);
                            let j = Vector6::new(n.x, n.y, n.z, sxn.x, sxn.y, sxn.z);
                            acc.h += w * j * j.transpose();
                            acc.g += w * j * r;
                        }
                        (residual, _) => {
                            // In point-to-plane mode a correspondence on a non-planar voxel (a pole,
                            // an edge) keeps a reduced point-to-point weight: such residuals are
                            // biased by the different sampling of map and sweep.
                            let scale = if residual == Residual::PointToPlane {
                                params.point_weight
                            } else {
                                1.0
                            };
                            let w = scale * kernel * kernel / (kernel + r3.norm_squared()).powi(2);
                            // J = [I | -hat(s)], JᵀJ and Jᵀr assembled blockwise.
                            let hs = skew(s);
                            let mut jtj = Matrix6::zeros();
                            jtj.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
                            jtj.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-hs));
                            jtj.fixed_view_mut::<3, 3>(3, 0).copy_from(&hs);
                            jtj.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-hs * hs));
                            let mut jtr = Vector6::zeros();
                            jtr.fixed_rows_mut::<3>(0).copy_from(&r3);
                            jtr.fixed_rows_mut::<3>(3).copy_from(&(hs * r3));
                            acc.h += w * jtj;
                            acc.g += w * jtr;
                        }
                    }
                    acc.n += 1;
                }
                acc
            })
            .reduce(Normal::zero, Normal::add);
        result.iterations = it + 1;
        result.correspondences = sys.n;
        result.degeneracy = degeneracy(&sys.h_plane, sys.n_plane);
        if sys.n < 6 {
            break;
        }
        let Some(chol) = sys.h.cholesky() else { break };
        let dx = -chol.solve(&sys.g);
        let step = Pose::from_parts(
            Translation3::new(dx[0], dx[1], dx[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(dx[3], dx[4], dx[5])),
        );
        moved
            .par_iter_mut()
            .for_each(|p| *p = (step * nalgebra::Point3::from(*p)).coords);
        icp = step * icp;
        stage_iterations += 1;
        let annealing = kernel > params.kernel_floor;
        // A wide-kernel stage only has to find the basin: it ends at a 10× looser step, or after
        // a few dozen iterations of slow creep along a weak direction; the last stage converges
        // to `params.convergence`.
        let tolerance = if annealing {
            10.0 * params.convergence
        } else {
            params.convergence
        };
        if dx.norm() < tolerance || (annealing && stage_iterations >= MAX_STAGE_ITERATIONS) {
            if annealing {
                kernel = (0.5 * kernel).max(params.kernel_floor);
                stage_iterations = 0;
                continue;
            }
            result.converged = true;
            break;
        }
    }
    result.map_from_sensor = icp * guess;
    result
}

pub(crate) fn degeneracy(h_plane: &Matrix6<f64>, n: usize) -> Degeneracy {
    if n == 0 {
        return Degeneracy::default();
    }
    let h = h_plane / n as f64;
    let t = SymmetricEigen::new(h.fixed_view::<3, 3>(0, 0).into_owned());
    let r = SymmetricEigen::new(h.fixed_view::<3, 3>(3, 3).into_owned());
    let (ti, tmin) = t
        .eigenvalues
        .iter()
        .copied()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, 0.0));
    let axis = t.eigenvectors.column(ti);
    Degeneracy {
        translation_min_eig: tmin.max(0.0),
        rotation_min_eig_m2: r.eigenvalues.min().max(0.0),
        weakest_translation_axis: [axis[0], axis[1], axis[2]],
        samples: n,
    }
}
