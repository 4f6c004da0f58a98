# The error names the base file itself, with the key inside it.
# expect: 32_base.yaml: key 'train.epohcs': unknown key
# expect: did you mean 'epochs'
base: bases/32_base.yaml
