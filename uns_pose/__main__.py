import sys

from uns_pose.cli import main

sys.exit(main())
