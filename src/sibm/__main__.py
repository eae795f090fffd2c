import sys

from sibm.cli import main

sys.exit(main())
