from services.base.common import run_main
from services.recorder.role import main

run_main(main, "recorder")
