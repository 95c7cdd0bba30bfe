from services.base.common import run_main
from services.simulator.role import main

run_main(main, "simulator")
