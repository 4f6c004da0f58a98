# expect: key 'resources.gpus'
resources: {gpus: -1}
