import sys

from absynth.cli import main

sys.exit(main())
