use super::*;
use nalgebra::Vector3;

#[test]
fn gaps_in_a_series_are_filled_from_either_side() {
    let nan = Vector3::new(f64::NAN, f64::NAN, f64::NAN);
    let mut a = vec![
        nan,
        Vector3::new(1.0, 0.0, 0.0),
        nan,
        nan,
        Vector3::new(4.0, 3.0, 0.0),
        nan,
    ];
    fill_gaps(&mut a);
    let x: Vec<f64> = a.iter().map(|v| v.x).collect();
    assert_eq!(x, vec![1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
    assert_eq!(a[2].y, 1.0);
    let mut none = vec![nan; 3];
    fill_gaps(&mut none);
    assert!(none.iter().all(|v| v.x.is_nan()));
}
