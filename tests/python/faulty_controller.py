#!/usr/bin/env python3
"""The example Python controller with one fault from a given request on, for the tests of
how the rig handles a plugged-in controller that misbehaves.

    faulty_controller.py nan|silent|exit FROM

nan: answers NaN; silent: stops answering (it stays alive); exit: exits with status 3.
"""

import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "../../examples/python"))
import pd_controller  # noqa: E402

FAULT, FROM = sys.argv[1], int(sys.argv[2])


def law(req):
    if req.seq >= FROM:
        if FAULT == "nan":
            return [math.nan] * 4, [math.nan] * 3
        if FAULT == "silent":
            time.sleep(3600)
        if FAULT == "exit":
            os._exit(3)
    return pd_controller.control(req)


sys.exit(pd_controller.main(law))
