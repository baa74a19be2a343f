from utm_gcs.cli import run

run()
