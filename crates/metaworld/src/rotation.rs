//! The one piece of `scipy.spatial.transform.Rotation` Meta-World uses:
//! `Rotation.from_matrix(geom_xmat).as_quat()` for object orientations in the observation.

/// `Rotation.from_matrix(m).as_quat()` for a row-major 3x3 rotation matrix (MuJoCo's
/// `xmat` layout): the unit quaternion in scipy's scalar-last order `[x, y, z, w]`.
///
/// Follows scipy's algorithm (Markley, "Unit Quaternion from Rotation Matrix", 2008): pick
/// the largest of the diagonal entries and the trace, build the quaternion from that
/// branch, normalise. The branch choice fixes the quaternion's sign, so it must match
/// scipy's exactly (ties go to the first maximum, as in scipy's `_argmax4`). scipy first
/// orthogonalises matrices that are not orthogonal; MuJoCo's matrices are orthogonal to
/// rounding, where that step changes nothing at the 1e-15 level.
pub fn quat_xyzw_from_matrix(m: &[f64; 9]) -> [f64; 4] {
    let at = |r: usize, c: usize| m[3 * r + c];
    let decision = [at(0, 0), at(1, 1), at(2, 2), at(0, 0) + at(1, 1) + at(2, 2)];
    let mut choice = 0;
    for (i, &d) in decision.iter().enumerate().skip(1) {
        if d > decision[choice] {
            choice = i;
        }
    }
    let mut q = [0.0; 4];
    if choice != 3 {
        let i = choice;
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        q[i] = 1.0 - decision[3] + 2.0 * at(i, i);
        q[j] = at(j, i) + at(i, j);
        q[k] = at(k, i) + at(i, k);
        q[3] = at(k, j) - at(j, k);
    } else {
        q[0] = at(2, 1) - at(1, 2);
        q[1] = at(0, 2) - at(2, 0);
        q[2] = at(1, 0) - at(0, 1);
        q[3] = 1.0 + decision[3];
    }
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    q.map(|v| v / norm)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(got: [f64; 4], expected: [f64; 4]) {
        for (g, e) in got.iter().zip(&expected) {
            assert!((g - e).abs() <= 1e-15, "{got:?} vs Python {expected:?}");
        }
    }

    #[test]
    fn matches_scipy_on_every_branch() {
        // $VENV/bin/python -c "from scipy.spatial.transform import Rotation as R; r = R.from_euler('xyz', E);
        //   print(list(r.as_matrix().ravel()), list(R.from_matrix(r.as_matrix()).as_quat()))"
        // for each E in the list above SCIPY_CASES.
        for (matrix, expected) in SCIPY_CASES {
            assert_close(quat_xyzw_from_matrix(&matrix), expected);
        }
    }

    #[test]
    fn identity_is_the_unit_quaternion() {
        assert_eq!(
            quat_xyzw_from_matrix(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
            [0.0, 0.0, 0.0, 1.0]
        );
    }

    /// (matrix, quaternion) pairs from scipy 1.16.3 for euler angles (xyz) [(0.01, -0.02, 0.03), (3.0, 0.1, 0.2), (0.1, 3.0, 0.2), (0.1, 0.2, 3.0), (1.2, -0.7, 2.5)].
    const SCIPY_CASES: [([f64; 9], [f64; 4]); 5] = [
        (
            [
                0.9993501304058157,
                -0.030193893788071503,
                -0.019688718490386496,
                0.02998950130242249,
                0.9994940580636471,
                -0.010595173764249458,
                0.019998666693333077,
                0.009997833434164497,
                0.9997500170828264,
            ],
            [
                0.005149156711107307,
                -0.009923590265184272,
                0.015048493391062734,
                0.9998242602518066,
            ],
        ),
        (
            [
                0.975170327201816,
                0.21048880748377113,
                -0.0688280093360492,
                0.1976768116540839,
                -0.967459606842533,
                -0.15794235423839853,
                -0.09983341664682817,
                0.14041499582363648,
                -0.9850466577114352,
            ],
            [
                0.990918335655843,
                0.10297660373488525,
                -0.0425517976391183,
                0.07527294110078356,
            ],
        ),
        (
            [
                -0.9702585582317057,
                -0.1838691509620552,
                0.1574498825106735,
                -0.19668114679174242,
                0.9779692785909887,
                -0.06994724175338254,
                -0.14112000805986724,
                -0.09883433339034589,
                -0.9850466577114351,
            ],
            [
                -0.0959411549971396,
                0.9916242350979187,
                -0.0425517976391183,
                0.07527294110078356,
            ],
        ),
        (
            [
                -0.9702585582317058,
                -0.16005034669787246,
                -0.18161006772759805,
                0.13830700336416255,
                -0.9822477063222623,
                0.12673048664421907,
                -0.19866933079506124,
                0.09784339500725572,
                0.9751703272018161,
            ],
            [
                -0.09594115499713958,
                0.056658019528632426,
                0.990918335655843,
                0.07527294110078356,
            ],
        ),
        (
            [
                -0.6127484352439199,
                0.2641744972653618,
                0.7448162122971819,
                0.4577367437253076,
                -0.6496448603879175,
                0.6069914569541442,
                0.6442176872376909,
                0.7128628131458087,
                0.27714649751343445,
            ],
            [
                0.4358181752837309,
                0.414112628804824,
                0.7967966793896157,
                0.060731379618770426,
            ],
        ),
    ];
}
