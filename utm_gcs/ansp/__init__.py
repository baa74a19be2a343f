"""utm_gcs.ansp."""

__all__: list[str] = []
