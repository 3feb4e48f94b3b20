//! Prometheus metrics: request counts by method, route and status, and latency histograms by
//! method and route, rendered in the text exposition format at `/metrics`.

use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    method: String,
    route: String,
    status: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    method: String,
    route: String,
}

fn latency_histogram() -> Histogram {
    // 0.5 ms … ~16 s.
    Histogram::new(exponential_buckets(0.0005, 2.0, 16))
}

#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    requests: Family<RequestLabels, Counter>,
    latency: Family<RouteLabels, Histogram, fn() -> Histogram>,
    /// Agent link and live view (`crate::agents`, `crate::live`).
    pub link: LinkMetrics,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct OutcomeLabels {
    pub outcome: String,
}

/// Counters of the agent link and the live view.
#[derive(Debug, Default)]
pub struct LinkMetrics {
    /// Telemetry batches by outcome: stored, duplicate, rejected, failed.
    pub batches: Family<OutcomeLabels, Counter>,
    /// Samples (per channel) newly stored.
    pub samples: Counter,
    /// Group-commit transactions of telemetry (`crate::agents::ingest`); batches per commit =
    /// `agent_batches` (stored + duplicate) / this.
    pub ingest_commits: Counter,
    pub agents_online: Gauge,
    pub live_clients: Gauge,
    /// Live frames dropped (stale telemetry displaced in a full client queue).
    pub live_dropped: Counter,
    /// Live clients disconnected because their queue was full of non-droppable events.
    pub live_slow_disconnects: Counter,
    /// Frames queued over all live clients now.
    pub live_queued: Gauge,
    /// Frames for the other replicas dropped because the NATS outbox was full
    /// (`crate::cluster`).
    pub cluster_dropped: Counter,
}

impl LinkMetrics {
    pub fn batch(&self, outcome: &str) {
        self.batches
            .get_or_create(&OutcomeLabels {
                outcome: outcome.to_owned(),
            })
            .inc();
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("tandem");
        let requests = Family::<RequestLabels, Counter>::default();
        let latency = Family::<RouteLabels, Histogram, fn() -> Histogram>::new_with_constructor(
            latency_histogram as fn() -> Histogram,
        );
        registry.register("http_requests", "HTTP requests handled", requests.clone());
        registry.register(
            "http_request_duration_seconds",
            "HTTP request latency",
            latency.clone(),
        );
        let link = LinkMetrics::default();
        registry.register(
            "agent_batches",
            "Telemetry batches received from agents, by outcome",
            link.batches.clone(),
        );
        registry.register(
            "agent_samples",
            "Telemetry samples newly stored",
            link.samples.clone(),
        );
        registry.register(
            "agent_ingest_commits",
            "Telemetry group-commit transactions (each stores many agents' batches)",
            link.ingest_commits.clone(),
        );
        registry.register(
            "agents_online",
            "Agents connected now",
            link.agents_online.clone(),
        );
        registry.register(
            "live_clients",
            "Live-view clients connected now",
            link.live_clients.clone(),
        );
        registry.register(
            "live_dropped_frames",
            "Stale live telemetry frames dropped for slow clients",
            link.live_dropped.clone(),
        );
        registry.register(
            "cluster_dropped",
            "Frames for the other replicas dropped because the NATS outbox was full",
            link.cluster_dropped.clone(),
        );
        registry.register(
            "live_slow_disconnects",
            "Live clients disconnected for not keeping up with events",
            link.live_slow_disconnects.clone(),
        );
        registry.register(
            "live_queued_frames",
            "Frames queued for live clients now",
            link.live_queued.clone(),
        );
        Self {
            registry,
            requests,
            latency,
            link,
        }
    }

    pub fn observe(&self, method: &str, route: &str, status: u16, elapsed: Duration) {
        self.requests
            .get_or_create(&RequestLabels {
                method: method.to_owned(),
                route: route.to_owned(),
                status: status.to_string(),
            })
            .inc();
        self.latency
            .get_or_create(&RouteLabels {
                method: method.to_owned(),
                route: route.to_owned(),
            })
            .observe(elapsed.as_secs_f64());
    }

    /// The text exposition.
    pub fn render(&self) -> String {
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }
}
