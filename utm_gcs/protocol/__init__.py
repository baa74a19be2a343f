"""utm_gcs.protocol."""

__all__: list[str] = []
