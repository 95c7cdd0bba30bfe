from services.base.common import run_main
from services.base.role import main

run_main(main, "base")
