from services.base.common import run_main
from services.controller_proxy.role import main

run_main(main, "controller_proxy")
