//! The order in which to sand the faces.
//!
//! A tour starts at the start pose (node 0: the scan station) and visits every face (nodes
//! 1..=n) once; it does not return. `cost[a][b]` is the cost of the transition from node a to
//! node b (paper eq. 12 over that transition's planned path), not necessarily symmetric.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Held–Karp is offered up to this many faces (2¹⁶ · 16 states).
pub const HELD_KARP_MAX_FACES: usize = 16;

/// A face order could not be computed.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum OrderError {
    /// The cost matrix is not square, or has no face.
    #[error(
        "the cost matrix must be square with at least one face besides the start: got {rows} rows, {columns} columns"
    )]
    BadMatrix {
        /// Rows.
        rows: usize,
        /// Columns of the first offending row.
        columns: usize,
    },
    /// A cost is negative or not finite.
    #[error("transition {from} → {to} has cost {cost}: costs must be finite and non-negative")]
    BadCost {
        /// From node.
        from: usize,
        /// To node.
        to: usize,
        /// The cost.
        cost: f64,
    },
    /// Too many faces for the exact method.
    #[error(
        "Held–Karp handles at most {HELD_KARP_MAX_FACES} faces, the object has {0}: use the genetic algorithm"
    )]
    TooManyFaces(usize),
}

/// A face order and its cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Tour {
    /// Face nodes (1..=n) in visiting order.
    pub order: Vec<usize>,
    /// Total cost from the start through every face.
    pub cost: f64,
}

fn check(cost: &[Vec<f64>]) -> Result<usize, OrderError> {
    let n = cost.len();
    if n < 2 {
        return Err(OrderError::BadMatrix { rows: n, columns: cost.first().map_or(0, Vec::len) });
    }
    for (a, row) in cost.iter().enumerate() {
        if row.len() != n {
            return Err(OrderError::BadMatrix { rows: n, columns: row.len() });
        }
        for (b, &c) in row.iter().enumerate() {
            if a != b && !(c.is_finite() && c >= 0.0) {
                return Err(OrderError::BadCost { from: a, to: b, cost: c });
            }
        }
    }
    Ok(n - 1)
}

/// The cost of visiting `order` from the start.
pub fn tour_cost(cost: &[Vec<f64>], order: &[usize]) -> f64 {
    let mut total = 0.0;
    let mut at = 0;
    for &face in order {
        total += cost[at][face];
        at = face;
    }
    total
}

/// The optimum by Held–Karp dynamic programming, O(2ⁿ n²).
pub fn held_karp(cost: &[Vec<f64>]) -> Result<Tour, OrderError> {
    let n = check(cost)?;
    if n > HELD_KARP_MAX_FACES {
        return Err(OrderError::TooManyFaces(n));
    }
    let full = 1usize << n;
    // best[set][last]: cheapest path from the start through `set` (faces as bits) ending at
    // face `last` (0-based), and its predecessor.
    let mut best = vec![f64::INFINITY; full * n];
    let mut previous = vec![usize::MAX; full * n];
    for last in 0..n {
        best[(1 << last) * n + last] = cost[0][last + 1];
    }
    for set in 1..full {
        for last in 0..n {
            let here = best[set * n + last];
            if set & (1 << last) == 0 || !here.is_finite() {
                continue;
            }
            for next in 0..n {
                if set & (1 << next) != 0 {
                    continue;
                }
                let grown = set | (1 << next);
                let candidate = here + cost[last + 1][next + 1];
                if candidate < best[grown * n + next] {
                    best[grown * n + next] = candidate;
                    previous[grown * n + next] = last;
                }
            }
        }
    }
    let everything = full - 1;
    let (mut last, total) = (0..n)
        .map(|l| (l, best[everything * n + l]))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, f64::INFINITY));
    let mut order = Vec::with_capacity(n);
    let mut set = everything;
    while last != usize::MAX {
        order.push(last + 1);
        let before = previous[set * n + last];
        set &= !(1 << last);
        last = before;
    }
    order.reverse();
    Ok(Tour { order, cost: total })
}

/// The optimum by trying every order (for checking; n! orders).
pub fn brute_force(cost: &[Vec<f64>]) -> Result<Tour, OrderError> {
    let n = check(cost)?;
    let mut order: Vec<usize> = (1..=n).collect();
    let mut best = Tour { order: order.clone(), cost: tour_cost(cost, &order) };
    // Heap's algorithm.
    let mut c = vec![0usize; n];
    let mut i = 0;
    while i < n {
        if c[i] < i {
            if i % 2 == 0 {
                order.swap(0, i);
            } else {
                order.swap(c[i], i);
            }
            let total = tour_cost(cost, &order);
            if total < best.cost {
                best = Tour { order: order.clone(), cost: total };
            }
            c[i] += 1;
            i = 0;
        } else {
            c[i] = 0;
            i += 1;
        }
    }
    Ok(best)
}

/// Settings of the genetic algorithm (the paper's numbers by default).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct GaParams {
    /// Individuals per generation.
    pub population: usize,
    /// Probability that two parents are crossed (order crossover).
    pub crossover: f64,
    /// Probability that a child is mutated (swap or inversion, half each).
    pub mutation: f64,
    /// Generations.
    pub generations: usize,
    /// Best individuals copied unchanged into the next generation.
    pub elite: usize,
    /// Contestants of each tournament selection.
    pub tournament: usize,
    /// Seed: the same seed gives the same order.
    pub seed: u64,
}

impl Default for GaParams {
    fn default() -> Self {
        // Population, crossover, mutation and generations are the paper's; strong selection
        // (tournaments of 20, 10 % elites) with duplicates mutated until new was the best of
        // the settings tried on the watch box (100 of 100 seeds optimal; tournaments of 2 with
        // 2 elites: 19).
        Self {
            population: 200,
            crossover: 0.9,
            mutation: 0.1,
            generations: 100,
            elite: 20,
            tournament: 20,
            seed: 1,
        }
    }
}

/// Order crossover (OX1): a slice of `a` in place, the rest in `b`'s order.
fn order_crossover(a: &[usize], b: &[usize], rng: &mut ChaCha8Rng) -> Vec<usize> {
    let n = a.len();
    let (mut i, mut j) = (rng.random_range(0..n), rng.random_range(0..n));
    if i > j {
        std::mem::swap(&mut i, &mut j);
    }
    let mut child = vec![usize::MAX; n];
    child[i..=j].copy_from_slice(&a[i..=j]);
    let mut taken = vec![false; n + 1];
    for &g in &a[i..=j] {
        taken[g] = true;
    }
    let mut slot = (j + 1) % n;
    for k in 0..n {
        let gene = b[(j + 1 + k) % n];
        if !taken[gene] {
            child[slot] = gene;
            taken[gene] = true;
            slot = (slot + 1) % n;
        }
    }
    child
}

fn mutate(order: &mut [usize], rng: &mut ChaCha8Rng) {
    let n = order.len();
    let (mut i, mut j) = (rng.random_range(0..n), rng.random_range(0..n));
    if rng.random_bool(0.5) {
        order.swap(i, j);
    } else {
        if i > j {
            std::mem::swap(&mut i, &mut j);
        }
        order[i..=j].reverse();
    }
}

/// The greedy tour: from the start, always on to the cheapest face not yet visited.
fn nearest_neighbour(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len() - 1;
    let mut visited = vec![false; n + 1];
    let mut order = Vec::with_capacity(n);
    let mut at = 0;
    for _ in 0..n {
        let next = (1..=n)
            .filter(|&b| !visited[b])
            .min_by(|&a, &b| cost[at][a].total_cmp(&cost[at][b]))
            .unwrap_or(1);
        visited[next] = true;
        order.push(next);
        at = next;
    }
    order
}

/// The paper's genetic algorithm: permutation encoding, tournament selection, order crossover,
/// swap/inversion mutation, elitism; the first individual is the nearest-neighbour tour.
/// Deterministic for a seed.
pub fn genetic(cost: &[Vec<f64>], params: &GaParams) -> Result<Tour, OrderError> {
    let n = check(cost)?;
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    if n == 1 {
        return Ok(Tour { order: vec![1], cost: cost[0][1] });
    }
    let size = params.population.max(2);
    let mut population: Vec<Vec<usize>> = (0..size)
        .map(|_| {
            let mut order: Vec<usize> = (1..=n).collect();
            for k in (1..n).rev() {
                order.swap(k, rng.random_range(0..=k));
            }
            order
        })
        .collect();
    // One individual is the greedy nearest-neighbour tour, so the search starts from a
    // reasonable order as well as from random ones.
    population[0] = nearest_neighbour(cost);
    let mut fitness: Vec<f64> = population.iter().map(|o| tour_cost(cost, o)).collect();
    for _ in 0..params.generations {
        let mut ranked: Vec<usize> = (0..size).collect();
        ranked.sort_by(|&a, &b| fitness[a].total_cmp(&fitness[b]));
        let mut next: Vec<Vec<usize>> =
            ranked.iter().take(params.elite.min(size)).map(|&i| population[i].clone()).collect();
        let pick = |rng: &mut ChaCha8Rng| {
            (0..params.tournament.max(1))
                .map(|_| rng.random_range(0..size))
                .min_by(|&a, &b| fitness[a].total_cmp(&fitness[b]))
                .unwrap_or(0)
        };
        while next.len() < size {
            let (a, b) = (pick(&mut rng), pick(&mut rng));
            let mut child = if rng.random_bool(params.crossover) {
                order_crossover(&population[a], &population[b], &mut rng)
            } else {
                population[a].clone()
            };
            if rng.random_bool(params.mutation) {
                mutate(&mut child, &mut rng);
            }
            next.push(child);
        }
        // Keep the population diverse: a child identical to one already in the next generation
        // is mutated again until it is new, so the search explores around the good orders
        // instead of filling up with copies of one.
        let mut seen = std::collections::HashSet::new();
        for child in next.iter_mut() {
            let mut tries = 0;
            while !seen.insert(child.clone()) && tries < 8 {
                mutate(child, &mut rng);
                tries += 1;
            }
        }
        population = next;
        fitness = population.iter().map(|o| tour_cost(cost, o)).collect();
    }
    let best = (0..size).min_by(|&a, &b| fitness[a].total_cmp(&fitness[b])).unwrap_or(0);
    Ok(Tour { order: population[best].clone(), cost: fitness[best] })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Costs between random points in a 4-D joint space with weights, squared distances (eq. 12
    /// for straight transitions sampled in equal steps is proportional to these).
    fn random_costs(n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let w = [1.0, 1.0, 0.2, 0.2];
        let nodes: Vec<[f64; 4]> = (0..=n)
            .map(|_| {
                [
                    rng.random_range(0.0..0.6),
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.17..1.75),
                    rng.random_range(-3.5..3.5),
                ]
            })
            .collect();
        nodes
            .iter()
            .map(|a| {
                nodes.iter().map(|b| (0..4).map(|j| (w[j] * (a[j] - b[j])).powi(2)).sum()).collect()
            })
            .collect()
    }

    #[test]
    fn held_karp_agrees_with_brute_force_on_8_faces() {
        for seed in 0..5 {
            let cost = random_costs(8, seed);
            let exact = held_karp(&cost).unwrap();
            let brute = brute_force(&cost).unwrap();
            assert!((exact.cost - brute.cost).abs() < 1e-12, "seed {seed}: {exact:?} vs {brute:?}");
            assert!((tour_cost(&cost, &exact.order) - exact.cost).abs() < 1e-12);
            let mut sorted = exact.order.clone();
            sorted.sort_unstable();
            assert_eq!(sorted, (1..=8).collect::<Vec<_>>());
        }
    }

    #[test]
    fn the_genetic_algorithm_is_deterministic_for_a_seed_and_never_beats_the_optimum() {
        let cost = random_costs(13, 3);
        let a = genetic(&cost, &GaParams { seed: 9, ..GaParams::default() }).unwrap();
        let b = genetic(&cost, &GaParams { seed: 9, ..GaParams::default() }).unwrap();
        assert_eq!(a, b);
        assert!((tour_cost(&cost, &a.order) - a.cost).abs() < 1e-12);
        assert!(a.cost >= held_karp(&cost).unwrap().cost - 1e-12);
        let mut sorted = a.order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (1..=13).collect::<Vec<_>>(), "a permutation of the faces");
    }

    #[test]
    fn bad_matrices_are_refused_with_the_reason() {
        assert!(matches!(held_karp(&[vec![0.0]]), Err(OrderError::BadMatrix { .. })));
        let bad = vec![vec![0.0, f64::NAN], vec![1.0, 0.0]];
        assert_eq!(
            held_karp(&bad).unwrap_err().to_string(),
            "transition 0 → 1 has cost NaN: costs must be finite and non-negative"
        );
        let big = random_costs(17, 1);
        assert_eq!(held_karp(&big).unwrap_err(), OrderError::TooManyFaces(17));
    }
}
