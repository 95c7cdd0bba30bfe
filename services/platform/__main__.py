from services.base.common import run_main
from services.platform.role import main

run_main(main, "platform")
