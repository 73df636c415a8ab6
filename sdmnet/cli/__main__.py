from sdmnet.cli import main

raise SystemExit(main())
