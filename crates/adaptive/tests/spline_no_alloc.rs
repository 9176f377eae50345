//! A counting global allocator (allocation-counter, this thread only) proves that evaluating
//! a spline path allocates nothing.

use adaptive::spline::{PathEnd, SplinePath};

#[test]
fn spline_evaluation_does_not_allocate() {
    let times = [0.0, 0.4, 1.0, 1.3, 2.0];
    let positions = [
        [0.0, 0.7, -1.6],
        [0.2, 1.1, -2.0],
        [-0.2, 0.6, -1.3],
        [0.1, 0.9, -1.8],
        [0.0, 0.7, -1.6],
    ];
    for end in [PathEnd::Hold, PathEnd::Loop] {
        let path = SplinePath::from_points(&times, &positions, end).unwrap();
        let mut sum = 0.0;
        let info = allocation_counter::measure(|| {
            for k in -500..3000 {
                let p = path.at(k as f64 * 1e-3);
                sum += p.q[0] + p.dq[1] + p.ddq[2];
            }
        });
        assert!(sum.is_finite());
        assert_eq!(
            (info.count_total, info.count_current),
            (0, 0),
            "{end:?}: at() allocated"
        );
    }
}
