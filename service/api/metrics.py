"""Prometheus metrics of one app instance (own registry, so several apps can live in one process).

With ``--workers > 1`` the workers share their counts through prometheus-client's multiprocess mode:
``part-serve`` points ``PROMETHEUS_MULTIPROC_DIR`` at a fresh folder before the workers start, every
worker writes its values there, and ``/metrics`` on any worker answers the sum over all of them.
"""

from __future__ import annotations

import os

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest, multiprocess

from service.results import PerceptionResponse

#: The environment variable that switches prometheus-client to multiprocess mode (read at its import).
MULTIPROC_DIR_ENV = "PROMETHEUS_MULTIPROC_DIR"

_LATENCY_BUCKETS = (0.002, 0.005, 0.01, 0.015, 0.025, 0.04, 0.06, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
_COUNT_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)


class Metrics:
    """Request counts by endpoint and status, latencies, batch sizes and parts per request."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "part_http_requests",
            "HTTP requests by endpoint (route template), method and status code.",
            ["endpoint", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "part_http_request_duration_seconds",
            "HTTP request latency by endpoint, seconds.",
            ["endpoint"],
            buckets=_LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.in_flight = Gauge(
            "part_http_requests_in_flight",
            "HTTP requests being served.",
            multiprocess_mode="livesum",
            registry=self.registry,
        )
        self.batch_parts = Histogram(
            "part_batch_parts",
            "Parts (rows) per batched model call.",
            buckets=_COUNT_BUCKETS,
            registry=self.registry,
        )
        self.batch_requests = Histogram(
            "part_batch_requests",
            "Requests per batched model call.",
            buckets=_COUNT_BUCKETS,
            registry=self.registry,
        )
        self.model_latency = Histogram(
            "part_model_duration_seconds",
            "Duration of one batched model call, seconds.",
            buckets=_LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.parts_per_request = Histogram(
            "part_parts_per_request",
            "Segments (parts) per perceive request, classified or not.",
            buckets=_COUNT_BUCKETS,
            registry=self.registry,
        )
        self.stage_latency = Histogram(
            "part_stage_duration_seconds",
            "Perceive request stages (decode, preprocess, queue, model, postprocess), seconds.",
            ["stage"],
            buckets=_LATENCY_BUCKETS,
            registry=self.registry,
        )

        self.refused = Counter(
            "part_requests_refused_total",
            "Perceive requests refused by admission control: queue_full or timeout (waited past the deadline).",
            ["reason"],
            registry=self.registry,
        )

        self.held = Counter(
            "part_refusals_held",
            "Refusals sent at the connection's last Retry-After turn because the client resent before it.",
            registry=self.registry,
        )

    def observe_refusal(self, reason: str) -> None:
        self.refused.labels(reason=reason).inc()

    def observe_held_refusal(self) -> None:
        self.held.inc()

    def observe_response(self, response: PerceptionResponse, parts: int) -> None:
        """A perceive answer: its stage timings (milliseconds in ``timings_ms``) and number of parts."""
        for stage in ("decode", "preprocess", "queue", "model", "postprocess"):
            if stage in response.timings_ms:
                self.stage_latency.labels(stage=stage).observe(response.timings_ms[stage] / 1000)
        self.parts_per_request.observe(parts)

    def observe_batch(self, rows: int, requests: int, seconds: float) -> None:
        self.batch_parts.observe(rows)
        self.batch_requests.observe(requests)
        self.model_latency.observe(seconds)

    def observe_request(self, endpoint: str, method: str, status: int, seconds: float) -> None:
        self.requests.labels(endpoint=endpoint, method=method, status=str(status)).inc()
        self.latency.labels(endpoint=endpoint).observe(seconds)

    def exposition(self) -> bytes:
        """The text exposition: this instance's registry, or every worker's values in multiprocess mode."""
        if os.environ.get(MULTIPROC_DIR_ENV):
            registry = CollectorRegistry()
            multiprocess.MultiProcessCollector(registry)
            return generate_latest(registry)
        return generate_latest(self.registry)

    @staticmethod
    def worker_exited() -> None:
        """In multiprocess mode, drop this process's live gauges (its requests in flight) from the sum."""
        if os.environ.get(MULTIPROC_DIR_ENV):
            multiprocess.mark_process_dead(os.getpid())
