"""Service configuration: one validated settings object, read from ``PART_*`` environment variables.

``part-serve`` turns its command-line flags into these variables, so every uvicorn worker process
builds the same :class:`Settings` in :func:`service.api.app.create_app`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from service.imaging import MAX_PIXELS
from service.model import SHIPPED_MODEL
from service.pipeline import Limits

ENV_PREFIX = "PART_"
LogLevel = Literal["debug", "info", "warning", "error", "critical"]


class SettingsError(ValueError):
    """A configuration value that does not parse or is out of range."""


class Settings(BaseModel):
    """Everything the service can be configured with; each field ``x`` has the env var ``PART_X``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = Field(default="127.0.0.1", description="Interface to listen on.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port (0 = any free port).")
    model: Path = Field(default=SHIPPED_MODEL, description="ONNX model file to serve.")
    workers: int = Field(default=1, ge=1, le=64, description="uvicorn worker processes.")
    max_batch: int = Field(default=64, ge=1, le=4096, description="Most parts in one batched model call.")
    max_delay_ms: float = Field(
        default=1.0,
        ge=0,
        le=1000,
        description="Longest wait for more requests to join a batch, milliseconds.",
    )
    max_body_mb: float = Field(default=20.0, gt=0, le=1024, description="Largest request body, megabytes.")
    max_pixels: int = Field(
        default=MAX_PIXELS,
        ge=1,
        description="Largest image, pixels (width x height); 1920x1080 sensors fit. No side may be longer than "
        "sqrt(2 x max_pixels) (2896 by default), which bounds an object's square crop window.",
    )
    max_segments: int = Field(
        default=Limits.max_segments, ge=1, le=65535, description="Most segments in one frame (more: 422)."
    )
    max_segments_per_object: int = Field(
        default=Limits.max_segments_per_object, ge=1, le=65535, description="Most segments in one object (more: 422)."
    )
    max_in_flight: int = Field(
        default=8, ge=1, le=4096, description="Perceive requests worked on at once by one worker."
    )
    max_queue: int = Field(
        default=16,
        ge=0,
        le=65536,
        description="Perceive requests waiting beyond those in flight; more are refused with 503 and Retry-After.",
    )
    request_timeout_ms: float = Field(
        default=500.0,
        gt=0,
        le=3_600_000,
        description="Longest wait of a perceive request for a place, milliseconds; longer: 503 and Retry-After.",
    )
    max_hold_s: float = Field(
        default=5.0,
        ge=0,
        le=60,
        description="Longest a 503 is held for a client that resent on the same connection before its Retry-After, "
        "seconds (0: never; e.g. behind a proxy whose connections carry many clients' requests).",
    )
    threads: int = Field(default=0, ge=0, le=256, description="onnxruntime intra-op threads (0 = one per core).")
    preprocess_threads: int = Field(
        default=0, ge=0, le=256, description="Threads decoding and preprocessing frames (0 = one per core)."
    )
    perceive_processes: int = Field(
        default=0,
        ge=0,
        le=256,
        description="Processes that perceive the frames, each with its own copy of the model, fed request by request "
        "by each worker (0: in the worker, on the preprocess threads, batching parts across requests). On several "
        "cores they work side by side where threads take turns on Python's interpreter lock: the throughput setting "
        "(docs/deploy.md).",
    )
    opencv_threads: int = Field(
        default=1,
        ge=0,
        le=256,
        description="OpenCV threads inside each image operation (0 = one per core, OpenCV's default). 1: the "
        "preprocess threads are the parallelism (1-2 ms less CPU a frame under load; a lone request may take "
        "0.5 ms longer).",
    )
    log_level: LogLevel = Field(default="info", description="Log level of the JSON logs.")
    shutdown_timeout_s: float = Field(
        default=30.0, gt=0, description="Longest wait for in-flight requests on shutdown, seconds."
    )

    @field_validator("log_level", mode="before")
    @classmethod
    def _lower_log_level(cls, value: object) -> object:
        return value.lower() if isinstance(value, str) else value

    @property
    def max_body_bytes(self) -> int:
        return int(self.max_body_mb * 1024 * 1024)

    @property
    def limits(self) -> Limits:
        """The per-frame work bounds of the pipeline."""
        return Limits(
            max_segments=self.max_segments,
            max_segments_per_object=self.max_segments_per_object,
            max_pixels=self.max_pixels,
        )

    @property
    def preprocess_pool_size(self) -> int:
        return self.preprocess_threads or (os.cpu_count() or 1)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides) -> Settings:
        """Settings from ``PART_*`` variables of ``environ`` (default ``os.environ``), then ``overrides``."""
        environ = os.environ if environ is None else environ
        values = {}
        for name in cls.model_fields:
            key = env_name(name)
            if key in environ:
                values[name] = environ[key]
        values.update({k: v for k, v in overrides.items() if v is not None})
        try:
            return cls.model_validate(values)
        except ValidationError as exc:
            problems = "; ".join(f"{env_name(str(e['loc'][0]))}: {e['msg']}" for e in exc.errors())
            raise SettingsError(f"invalid configuration: {problems}") from None

    def to_env(self) -> dict[str, str]:
        """The ``PART_*`` variables that reproduce these settings in another process."""
        return {env_name(k): str(v) for k, v in self.model_dump().items()}


def env_name(field: str) -> str:
    """``max_batch`` -> ``PART_MAX_BATCH``."""
    return ENV_PREFIX + field.upper()
