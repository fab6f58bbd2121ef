//! Pedersen's tuned swarm parameters ("Good Parameters for Particle Swarm Optimization", Hvass
//! Labs HL1001, 2010, as his SwarmOps library ships them), chosen by problem dimension and
//! evaluation budget.

use serde::{Deserialize, Serialize};

/// One of Pedersen's parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SwarmParams {
    /// Swarm size S.
    pub swarm_size: usize,
    /// Inertia weight omega.
    pub omega: f64,
    /// Attraction to the particle's own best, phi_p (0 for MOL).
    pub phi_p: f64,
    /// Attraction to the swarm's best, phi_g.
    pub phi_g: f64,
}

/// A table row: the dimension and budget it was tuned for, and the set.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TableRow {
    /// Problem dimension the set was tuned for.
    pub dims: usize,
    /// Evaluation budget the set was tuned for.
    pub evaluations: u64,
    /// `'A'`, `'B'`, `'C'`, or `'-'` where the budget has one set.
    pub variant: char,
    /// The parameters.
    pub params: SwarmParams,
}

const fn row(
    dims: usize,
    evaluations: u64,
    variant: char,
    s: usize,
    w: f64,
    p: f64,
    g: f64,
) -> TableRow {
    TableRow {
        dims,
        evaluations,
        variant,
        params: SwarmParams {
            swarm_size: s,
            omega: w,
            phi_p: p,
            phi_g: g,
        },
    }
}

/// PSO sets [S, omega, phi_p, phi_g] (non-parallel PSO, HL1001 Table 1 via SwarmOps).
pub const PSO_TABLE: &[TableRow] = &[
    row(2, 400, 'A', 25, 0.3925, 2.5586, 1.3358),
    row(2, 400, 'B', 29, -0.4349, -0.6504, 2.2073),
    row(2, 4000, 'A', 156, 0.4091, 2.1304, 1.0575),
    row(2, 4000, 'B', 237, -0.2887, 0.4862, 2.5067),
    row(5, 1000, 'A', 63, -0.3593, -0.7238, 2.0289),
    row(5, 1000, 'B', 47, -0.1832, 0.5287, 3.1913),
    row(5, 10000, 'A', 223, -0.3699, -0.1207, 3.3657),
    row(5, 10000, 'B', 203, 0.5069, 2.5524, 1.0056),
    row(10, 2000, 'A', 63, 0.6571, 1.6319, 0.6239),
    row(10, 2000, 'B', 204, -0.2134, -0.3344, 2.3259),
    row(10, 20000, '-', 53, -0.3488, -0.2746, 4.8976),
    row(20, 40000, '-', 69, -0.4438, -0.2699, 3.3950),
    row(20, 400000, 'A', 149, -0.3236, -0.1136, 3.9789),
    row(20, 400000, 'B', 60, -0.4736, -0.9700, 3.7904),
    row(20, 400000, 'C', 256, -0.3499, -0.0513, 4.9087),
    row(30, 60000, '-', 134, -0.1618, 1.8903, 2.1225),
    row(30, 600000, '-', 95, -0.6031, -0.6485, 2.6475),
    row(50, 100000, '-', 106, -0.2256, -0.1564, 3.8876),
    row(100, 200000, '-', 161, -0.2089, -0.0787, 3.7637),
];

/// MOL sets [S, omega, phi_g] (Pedersen & Chipperfield 2010 via SwarmOps); phi_p is 0.
pub const MOL_TABLE: &[TableRow] = &[
    row(2, 400, 'A', 23, -0.3328, 0.0, 2.8446),
    row(2, 400, 'B', 50, 0.2840, 0.0, 1.9466),
    row(2, 4000, 'A', 183, -0.2797, 0.0, 3.0539),
    row(2, 4000, 'B', 139, 0.6372, 0.0, 1.0949),
    row(5, 1000, '-', 50, -0.3085, 0.0, 2.0273),
    row(5, 10000, '-', 96, -0.3675, 0.0, 4.1710),
    row(10, 2000, '-', 60, -0.2700, 0.0, 2.9708),
    row(10, 20000, '-', 116, -0.3518, 0.0, 3.8304),
    row(20, 40000, '-', 228, -0.3747, 0.0, 4.2373),
    row(20, 400000, 'A', 125, -0.2575, 0.0, 4.6713),
    row(20, 400000, 'B', 67, -0.4882, 0.0, 2.7923),
    row(30, 60000, '-', 198, -0.2723, 0.0, 3.8283),
    row(30, 600000, '-', 134, -0.4300, 0.0, 3.0469),
    row(50, 100000, '-', 290, -0.3067, 0.0, 3.6223),
    row(100, 200000, '-', 219, -0.1685, 0.0, 3.9162),
];

/// Picks the row tuned for the dimension nearest `dims` and, among those, the budget nearest
/// `evaluations` (both on a log scale), then the requested variant where there is a choice.
pub fn choose(table: &[TableRow], dims: usize, evaluations: u64, variant: Variant) -> TableRow {
    let log_gap = |a: f64, b: f64| (a.max(1.0).ln() - b.max(1.0).ln()).abs();
    let nearest_dims = table
        .iter()
        .map(|r| r.dims)
        .min_by(|a, b| log_gap(*a as f64, dims as f64).total_cmp(&log_gap(*b as f64, dims as f64)))
        .expect("the table is not empty");
    let nearest_evals = table
        .iter()
        .filter(|r| r.dims == nearest_dims)
        .map(|r| r.evaluations)
        .min_by(|a, b| {
            log_gap(*a as f64, evaluations as f64)
                .total_cmp(&log_gap(*b as f64, evaluations as f64))
        })
        .expect("a dimension has rows");
    let wanted = match variant {
        Variant::A => 'A',
        Variant::B => 'B',
    };
    let rows: Vec<&TableRow> = table
        .iter()
        .filter(|r| r.dims == nearest_dims && r.evaluations == nearest_evals)
        .collect();
    **rows
        .iter()
        .find(|r| r.variant == wanted)
        .unwrap_or(&rows[0])
}

/// Pedersen parameter-set variant for budgets that have more than one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Variant {
    /// The first set of the table.
    A,
    /// The second set of the table.
    B,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_problem_gets_the_2_dim_4000_row() {
        let r = choose(PSO_TABLE, 2, 4000, Variant::A);
        assert_eq!(r.params.swarm_size, 156);
        assert_eq!(r.params.omega, 0.4091);
        let r = choose(PSO_TABLE, 2, 3000, Variant::B);
        assert_eq!((r.evaluations, r.params.swarm_size), (4000, 237));
        let r = choose(PSO_TABLE, 2, 500, Variant::A);
        assert_eq!(r.evaluations, 400);
        let r = choose(MOL_TABLE, 2, 4000, Variant::A);
        assert_eq!(r.params.swarm_size, 183);
        // A dimension with a single set ignores the variant.
        let r = choose(PSO_TABLE, 30, 60000, Variant::B);
        assert_eq!(r.params.swarm_size, 134);
    }
}
