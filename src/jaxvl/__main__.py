from jaxvl.cli.main import main

raise SystemExit(main())
