import sys

from mixioc.cli import main

sys.exit(main())
