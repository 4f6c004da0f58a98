# expect: key 'base': base config file not found
base: does_not_exist.yaml
