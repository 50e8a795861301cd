import sys

from twiplab.cli import main

sys.exit(main())
