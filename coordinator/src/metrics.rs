//! What `/metrics` exports (Prometheus text format, via `prometheus-client`).

use std::sync::atomic::AtomicU64;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use crate::pool::Pool;

/// The coordinator's metrics.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    workers: Gauge,
    tasks_in_flight: Gauge,
    tasks_waiting: Gauge,
    episodes: Counter,
    episodes_per_second: Gauge<f64, AtomicU64>,
    iteration_seconds: Histogram,
    iterations: Counter,
    results_ignored: Gauge,
    results_rejected: Gauge,
    workers_dropped: Gauge,
    leases_reissued: Gauge,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new()
    }
}

impl Metrics {
    /// Registers every metric.
    pub fn new() -> Metrics {
        let mut registry = Registry::with_prefix("fidvr");
        let m = Metrics {
            workers: Gauge::default(),
            tasks_in_flight: Gauge::default(),
            tasks_waiting: Gauge::default(),
            episodes: Counter::default(),
            episodes_per_second: Gauge::default(),
            iteration_seconds: Histogram::new([
                0.01, 0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 300.0,
            ]),
            iterations: Counter::default(),
            results_ignored: Gauge::default(),
            results_rejected: Gauge::default(),
            workers_dropped: Gauge::default(),
            leases_reissued: Gauge::default(),
            registry: Registry::default(),
        };
        registry.register("workers", "Workers connected", m.workers.clone());
        registry.register(
            "tasks_in_flight",
            "Tasks leased to workers",
            m.tasks_in_flight.clone(),
        );
        registry.register(
            "tasks_waiting",
            "Tasks waiting for a worker",
            m.tasks_waiting.clone(),
        );
        registry.register("episodes", "Episodes simulated", m.episodes.clone());
        registry.register(
            "episodes_per_second",
            "Episodes per second over the last closed iteration",
            m.episodes_per_second.clone(),
        );
        registry.register(
            "iteration_seconds",
            "Wall time of a training iteration",
            m.iteration_seconds.clone(),
        );
        registry.register("iterations", "Iterations closed", m.iterations.clone());
        registry.register(
            "results_ignored",
            "Late or duplicate task results, or results from a worker without the lease, ignored",
            m.results_ignored.clone(),
        );
        registry.register(
            "results_rejected",
            "Task results rejected as invalid (their tasks re-leased)",
            m.results_rejected.clone(),
        );
        registry.register(
            "workers_dropped",
            "Workers dropped after repeated invalid results",
            m.workers_dropped.clone(),
        );
        registry.register(
            "leases_reissued",
            "Leases re-issued after a deadline or a lost worker",
            m.leases_reissued.clone(),
        );
        Metrics { registry, ..m }
    }

    /// Episodes outside an iteration (the start evaluation).
    pub fn episodes(&self, n: u64) {
        self.episodes.inc_by(n);
    }

    /// An iteration closed after `seconds` with `episodes` episodes.
    pub fn iteration(&self, seconds: f64, episodes: u64) {
        self.episodes.inc_by(episodes);
        self.iterations.inc();
        self.iteration_seconds.observe(seconds);
        if seconds > 0.0 {
            self.episodes_per_second.set(episodes as f64 / seconds);
        }
    }

    /// The text exposition, with the pool's gauges read now.
    pub fn render(&self, pool: &Pool) -> String {
        let (workers, leased, waiting) = pool.gauges();
        let c = pool.counters();
        self.workers.set(workers as i64);
        self.tasks_in_flight.set(leased as i64);
        self.tasks_waiting.set(waiting as i64);
        self.results_ignored.set(c.ignored as i64);
        self.results_rejected.set(c.rejected as i64);
        self.workers_dropped.set(c.dropped_workers as i64);
        self.leases_reissued.set(c.reissued as i64);
        let mut out = String::new();
        prometheus_client::encoding::text::encode(&mut out, &self.registry)
            .expect("writing to a String cannot fail");
        out
    }
}
