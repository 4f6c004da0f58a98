# expect: key 'imports[0]': cannot import plugin module
imports: [no_such_plugin_module_xyz]
