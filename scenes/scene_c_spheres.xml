<?xml version="1.0" encoding="utf-8"?>
<!-- Scene (c): three diffuse spheres (ids sphere_3, sphere_5, sphere_9: meant
     for visibility SH orders 3, 5 and 9) hovering 0.1 above a ground plane and
     casting shadows on it, under the bright order-9 band-limited light from
     above (20 degrees off zenith toward azimuth -135) env_bl9_top; SH
     coefficients in assets/env_bl9_top_sh.npy, world z-up convention of
     mi_shprod.sh. The envmap has the identity to_world on purpose (see
     mi_shprod/scenegen/envmaps.py). Regenerate assets: python -m mi_shprod.scenegen -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="integrator" value="shprt"/>
    <default name="envmap" value="assets/env_bl9_top.exr"/>
    <!-- the envmap is painted in world axes (z up, identity to_world): `python -m mi_shprod relight`
         turns it about world z (its default is the envmap's own up axis, local +y) -->
    <default name="relight_axis" value="0, 0, 1"/>
    <!-- shprt-only properties (Mitsuba ignores unused defaults; mi_shprod.validate.prt_integrator
         reads every "shprt_<property>" default): visibility orders 3, 5 and 9 (paper Fig. 11);
         'auto' would give all three the same order -->
    <default name="shprt_visibility_orders" value="sphere_3:3, sphere_5:5, sphere_9:9"/>
    <default name="shprt_light_order" value="9"/>

    <integrator type="$integrator"/>

    <sensor type="perspective" id="camera">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, -4.8, 2.9" target="0, 0.1, 0.35" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="envmap" id="envmap">
        <string name="filename" value="$envmap"/>
    </emitter>

    <shape type="ply" id="sphere_3">
        <string name="filename" value="assets/sphere.ply"/>
        <transform name="to_world">
            <scale value="0.5"/>
            <translate x="-1.3" z="0.6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.7, 0.25, 0.2"/>
        </bsdf>
    </shape>

    <shape type="ply" id="sphere_5">
        <string name="filename" value="assets/sphere.ply"/>
        <transform name="to_world">
            <scale value="0.5"/>
            <translate z="0.6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.25, 0.65, 0.3"/>
        </bsdf>
    </shape>

    <shape type="ply" id="sphere_9">
        <string name="filename" value="assets/sphere.ply"/>
        <transform name="to_world">
            <scale value="0.5"/>
            <translate x="1.3" z="0.6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.25, 0.35, 0.75"/>
        </bsdf>
    </shape>

    <shape type="ply" id="plane">
        <string name="filename" value="assets/plane.ply"/>
        <transform name="to_world">
            <scale value="4"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
        </bsdf>
    </shape>
</scene>
