from services.base.common import run_main
from services.interface.role import main

run_main(main, "interface")
