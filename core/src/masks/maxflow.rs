//! Minimum s-t cut on a graph with terminal links, by the Boykov-Kolmogorov augmenting-path algorithm
//! (search trees grown from both terminals and reused between augmentations), the standard solver for
//! the grid graphs of graph-cut segmentation. No maintained Rust crate offers it; pathfinding's
//! Edmonds-Karp is far too slow for images.

const NONE: u32 = u32::MAX;
/// Parent marker of a node linked directly to its terminal.
const TERMINAL: u32 = u32::MAX - 1;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tree {
    Free,
    Source,
    Sink,
}

#[derive(Debug, Clone)]
struct Arc {
    head: u32,
    /// Index of the reverse arc.
    sister: u32,
    residual: f32,
}

/// A flow graph: `add_node`, `add_edge`, `add_terminal`, then `max_flow` and `is_source_side`.
#[derive(Debug, Clone, Default)]
pub struct Graph {
    /// Residual capacity from the source (> 0) or to the sink (< 0).
    terminal: Vec<f32>,
    /// The node each arc leaves (arcs come in sister pairs, so this is the sister's head).
    tails: Vec<u32>,
    /// Each node's arcs, in the order they were added: `adjacency[offsets[v]..offsets[v + 1]]`,
    /// built by `max_flow` (one allocation, not one list per node).
    offsets: Vec<u32>,
    adjacency: Vec<u32>,
    arcs: Vec<Arc>,
    tree: Vec<Tree>,
    parent: Vec<u32>,
    flow: f64,
}

impl Graph {
    pub fn with_capacity(nodes: usize, edges: usize) -> Self {
        Self {
            terminal: Vec::with_capacity(nodes),
            tails: Vec::with_capacity(2 * edges),
            arcs: Vec::with_capacity(2 * edges),
            ..Self::default()
        }
    }

    pub fn add_node(&mut self) -> usize {
        self.terminal.push(0.0);
        self.terminal.len() - 1
    }

    pub fn len(&self) -> usize {
        self.terminal.len()
    }

    pub fn is_empty(&self) -> bool {
        self.terminal.is_empty()
    }

    /// Capacities from the source to `node` and from `node` to the sink (both >= 0).
    pub fn add_terminal(&mut self, node: usize, source: f32, sink: f32) {
        // Only the difference matters for the cut; the common part is flow already pushed.
        let common = source.min(sink);
        self.flow += f64::from(common.max(0.0));
        self.terminal[node] += source - sink;
    }

    /// An edge with capacity `forward` from a to b and `backward` from b to a.
    pub fn add_edge(&mut self, a: usize, b: usize, forward: f32, backward: f32) {
        let i = self.arcs.len() as u32;
        self.arcs.push(Arc { head: b as u32, sister: i + 1, residual: forward.max(0.0) });
        self.arcs.push(Arc { head: a as u32, sister: i, residual: backward.max(0.0) });
        self.tails.push(a as u32);
        self.tails.push(b as u32);
    }

    /// Groups the arcs by the node they leave (a counting sort, stable in arc order).
    fn build_adjacency(&mut self) {
        let n = self.len();
        let mut offsets = vec![0u32; n + 1];
        for &t in &self.tails {
            offsets[t as usize + 1] += 1;
        }
        for v in 0..n {
            offsets[v + 1] += offsets[v];
        }
        let mut next = offsets.clone();
        let mut adjacency = vec![0u32; self.tails.len()];
        for (a, &t) in self.tails.iter().enumerate() {
            adjacency[next[t as usize] as usize] = a as u32;
            next[t as usize] += 1;
        }
        (self.offsets, self.adjacency) = (offsets, adjacency);
    }

    /// Computes the maximum flow (= minimum cut value).
    pub fn max_flow(&mut self) -> f64 {
        self.build_adjacency();
        let n = self.len();
        self.tree = vec![Tree::Free; n];
        self.parent = vec![NONE; n];
        let mut active: std::collections::VecDeque<u32> = std::collections::VecDeque::new();
        for v in 0..n {
            if self.terminal[v] > 0.0 {
                self.tree[v] = Tree::Source;
                self.parent[v] = TERMINAL;
                active.push_back(v as u32);
            } else if self.terminal[v] < 0.0 {
                self.tree[v] = Tree::Sink;
                self.parent[v] = TERMINAL;
                active.push_back(v as u32);
            }
        }
        let mut orphans: Vec<u32> = Vec::new();
        while let Some(&v) = active.front() {
            let v = v as usize;
            if self.tree[v] == Tree::Free {
                active.pop_front();
                continue;
            }
            // Grow: find an arc from v's tree into the other tree.
            let mut meeting: Option<u32> = None;
            for k in self.offsets[v] as usize..self.offsets[v + 1] as usize {
                let a = self.adjacency[k] as usize;
                let head = self.arcs[a].head as usize;
                // Residual in the direction of the tree's flow: away from the source, towards the sink.
                let cap = if self.tree[v] == Tree::Source {
                    self.arcs[a].residual
                } else {
                    self.arcs[self.arcs[a].sister as usize].residual
                };
                if cap <= 0.0 {
                    continue;
                }
                match self.tree[head] {
                    Tree::Free => {
                        self.tree[head] = self.tree[v];
                        self.parent[head] = self.arcs[a].sister; // arc from head back to v
                        active.push_back(head as u32);
                    }
                    t if t != self.tree[v] => {
                        meeting = Some(if self.tree[v] == Tree::Source { a as u32 } else { self.arcs[a].sister });
                        break;
                    }
                    _ => {}
                }
            }
            let Some(bridge) = meeting else {
                active.pop_front();
                continue;
            };
            self.augment(bridge, &mut orphans);
            self.adopt(&mut orphans, &mut active);
        }
        self.flow
    }

    /// Pushes the bottleneck along source -> ... -> tail(bridge) -> head(bridge) -> ... -> sink.
    fn augment(&mut self, bridge: u32, orphans: &mut Vec<u32>) {
        let b = bridge as usize;
        let tail = self.arcs[self.arcs[b].sister as usize].head as usize;
        let head = self.arcs[b].head as usize;
        let mut bottleneck = self.arcs[b].residual;
        // Source side: walk from tail up to the source.
        let mut v = tail;
        loop {
            let p = self.parent[v];
            if p == TERMINAL {
                bottleneck = bottleneck.min(self.terminal[v]);
                break;
            }
            // parent[v] is the arc from v to its parent; flow goes parent -> v, i.e. on its sister.
            bottleneck = bottleneck.min(self.arcs[self.arcs[p as usize].sister as usize].residual);
            v = self.arcs[p as usize].head as usize;
        }
        let mut v = head;
        loop {
            let p = self.parent[v];
            if p == TERMINAL {
                bottleneck = bottleneck.min(-self.terminal[v]);
                break;
            }
            bottleneck = bottleneck.min(self.arcs[p as usize].residual);
            v = self.arcs[p as usize].head as usize;
        }
        // Push.
        self.arcs[b].residual -= bottleneck;
        let s = self.arcs[b].sister as usize;
        self.arcs[s].residual += bottleneck;
        let mut v = tail;
        loop {
            let p = self.parent[v];
            if p == TERMINAL {
                self.terminal[v] -= bottleneck;
                if self.terminal[v] <= 0.0 {
                    self.parent[v] = NONE;
                    orphans.push(v as u32);
                }
                break;
            }
            let down = self.arcs[p as usize].sister as usize;
            self.arcs[down].residual -= bottleneck;
            self.arcs[p as usize].residual += bottleneck;
            let up = self.arcs[p as usize].head as usize;
            if self.arcs[down].residual <= 0.0 {
                self.parent[v] = NONE;
                orphans.push(v as u32);
            }
            v = up;
        }
        let mut v = head;
        loop {
            let p = self.parent[v];
            if p == TERMINAL {
                self.terminal[v] += bottleneck;
                if self.terminal[v] >= 0.0 {
                    self.parent[v] = NONE;
                    orphans.push(v as u32);
                }
                break;
            }
            let up_arc = p as usize;
            self.arcs[up_arc].residual -= bottleneck;
            let s = self.arcs[up_arc].sister as usize;
            self.arcs[s].residual += bottleneck;
            let up = self.arcs[up_arc].head as usize;
            if self.arcs[up_arc].residual <= 0.0 {
                self.parent[v] = NONE;
                orphans.push(v as u32);
            }
            v = up;
        }
        self.flow += f64::from(bottleneck);
    }

    /// Whether `v`'s chain of parents still reaches its terminal.
    fn rooted(&self, mut v: usize) -> bool {
        let mut steps = 0;
        loop {
            match self.parent[v] {
                TERMINAL => return true,
                NONE => return false,
                p => v = self.arcs[p as usize].head as usize,
            }
            steps += 1;
            if steps > self.len() {
                return false;
            }
        }
    }

    /// Re-attaches orphans to their tree through a residual arc, or frees them.
    fn adopt(&mut self, orphans: &mut Vec<u32>, active: &mut std::collections::VecDeque<u32>) {
        while let Some(v) = orphans.pop() {
            let v = v as usize;
            let tree = self.tree[v];
            let mut new_parent = NONE;
            for k in self.offsets[v] as usize..self.offsets[v + 1] as usize {
                let a = self.adjacency[k] as usize;
                let u = self.arcs[a].head as usize;
                if self.tree[u] != tree || self.parent[u] == NONE {
                    continue;
                }
                // Flow must be able to go u -> v (source tree) or v -> u (sink tree).
                let cap = if tree == Tree::Source {
                    self.arcs[self.arcs[a].sister as usize].residual
                } else {
                    self.arcs[a].residual
                };
                if cap > 0.0 && self.rooted(u) {
                    new_parent = a as u32;
                    break;
                }
            }
            if new_parent != NONE {
                self.parent[v] = new_parent;
                continue;
            }
            // Free v: its children become orphans, its tree neighbours may grow into it again.
            for k in self.offsets[v] as usize..self.offsets[v + 1] as usize {
                let a = self.adjacency[k] as usize;
                let u = self.arcs[a].head as usize;
                if self.tree[u] != tree {
                    continue;
                }
                let p = self.parent[u];
                if p != NONE && p != TERMINAL && self.arcs[p as usize].head as usize == v {
                    self.parent[u] = NONE;
                    orphans.push(u as u32);
                }
                let cap = if tree == Tree::Source {
                    self.arcs[self.arcs[a].sister as usize].residual
                } else {
                    self.arcs[a].residual
                };
                if cap > 0.0 {
                    active.push_back(u as u32);
                }
            }
            self.tree[v] = Tree::Free;
        }
    }

    /// After `max_flow`: whether `node` is on the source side of the minimum cut.
    pub fn is_source_side(&self, node: usize) -> bool {
        self.tree.get(node) == Some(&Tree::Source)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Cut value of a labelling: source-side nodes pay their sink capacity, sink-side their source
    /// capacity, and every edge from the source side to the sink side its capacity.
    fn cut_value(n: usize, terminals: &[(f32, f32)], edges: &[(usize, usize, f32, f32)], side: &[bool]) -> f64 {
        let mut c = 0.0;
        for v in 0..n {
            c += f64::from(if side[v] { terminals[v].1 } else { terminals[v].0 });
        }
        for &(a, b, f, r) in edges {
            if side[a] && !side[b] {
                c += f64::from(f);
            }
            if side[b] && !side[a] {
                c += f64::from(r);
            }
        }
        c
    }

    #[test]
    fn matches_brute_force_on_random_small_graphs() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for trial in 0..300 {
            let n = rng.random_range(2..10);
            let terminals: Vec<(f32, f32)> =
                (0..n).map(|_| (rng.random_range(0..6) as f32, rng.random_range(0..6) as f32)).collect();
            let mut edges = Vec::new();
            for _ in 0..rng.random_range(0..20) {
                let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
                if a != b {
                    edges.push((a, b, rng.random_range(0..5) as f32, rng.random_range(0..5) as f32));
                }
            }
            let mut g = Graph::with_capacity(n, edges.len());
            for _ in 0..n {
                g.add_node();
            }
            for (v, &(s, t)) in terminals.iter().enumerate() {
                g.add_terminal(v, s, t);
            }
            for &(a, b, f, r) in &edges {
                g.add_edge(a, b, f, r);
            }
            let flow = g.max_flow();
            let side: Vec<bool> = (0..n).map(|v| g.is_source_side(v)).collect();
            let best = (0..1u32 << n)
                .map(|m| cut_value(n, &terminals, &edges, &(0..n).map(|v| m >> v & 1 == 1).collect::<Vec<_>>()))
                .fold(f64::INFINITY, f64::min);
            assert!((flow - best).abs() < 1e-4, "trial {trial}: flow {flow} vs min cut {best}");
            let ours = cut_value(n, &terminals, &edges, &side);
            assert!((ours - best).abs() < 1e-4, "trial {trial}: the returned cut costs {ours}, the minimum {best}");
        }
    }

    #[test]
    fn a_grid_splits_along_its_weak_column() {
        // 10 x 6 grid, strong links except across column 6 -> 7; the left edge is tied to the source and
        // the right edge to the sink.
        let (w, h) = (10, 6);
        let mut g = Graph::with_capacity(w * h, 2 * w * h);
        for _ in 0..w * h {
            g.add_node();
        }
        for y in 0..h {
            g.add_terminal(y * w, 100.0, 0.0);
            g.add_terminal(y * w + w - 1, 0.0, 100.0);
            for x in 0..w - 1 {
                let c = if x == 6 { 1.0 } else { 10.0 };
                g.add_edge(y * w + x, y * w + x + 1, c, c);
            }
            if y + 1 < h {
                for x in 0..w {
                    g.add_edge(y * w + x, (y + 1) * w + x, 10.0, 10.0);
                }
            }
        }
        assert!((g.max_flow() - 6.0).abs() < 1e-6);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(g.is_source_side(y * w + x), x <= 6, "({x}, {y})");
            }
        }
    }
}
