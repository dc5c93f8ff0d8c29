"""View-selection inspector app: ``panel serve apps/views.py --args SESSION [--model FILE] [--calibration FILE]``
(or ``cellkit serve views SESSION``). The pictures over HTTP, as ``cellkit serve views`` serves them:
``panel serve apps/views.py --plugins cellkit.widgets.people.views.tile_route --args SESSION --tile-route``."""

import sys

from cellkit.widgets.people.views.views_page import views_app_from_args

views_app_from_args(sys.argv[1:]).servable(title="cellkit · view selection")
