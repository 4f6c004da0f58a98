# expect: key 'eval.postproc': unknown postproc
base: {eval: {postproc: smoooth}}
