"""utm_gcs.io."""

__all__: list[str] = []
