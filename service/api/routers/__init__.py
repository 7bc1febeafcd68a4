"""The API's routers: ``health`` (v1 probes and ``/metrics``), ``v1`` (perception), ``v2`` (KServe V2)."""
