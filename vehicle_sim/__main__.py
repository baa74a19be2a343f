from vehicle_sim.cli import run

run()
